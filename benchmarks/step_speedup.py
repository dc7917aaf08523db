"""Benchmark: a training step (or streaming frame) on today's code against the old path, side by side.

The old path is the code of a git revision (default: the one before issue 38's changes) for the
functions that changed: ``sample_multiview`` (grid_sample over every camera) and ``heatmap_targets``
(over every padded agent slot), and the image convolutions channels-last in training too (now NCHW
for float32 training on a CPU, ``precision.conv_layout``). Two copies of one model with the same weights take turns, a step
(or frame) each, in one process, so the machine's load falls on both alike; medians and the median of
the per-round ratios. The first step's losses of the two are printed side by side (the same to float
tolerance: tests/vip3d/model/test_model_geometry.py asserts it).

    python benchmarks/step_speedup.py --data DIR [--preset cpu-small] [--init W] [--threads 1] [--rounds 8] [--streaming]
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import time
import types
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def old_module(rev: str, path: str) -> types.ModuleType:
    """The module at ``path`` as it was in git revision ``rev`` (imported under another name)."""
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:{path}"], capture_output=True, text=True,
                         check=True).stdout
    module = types.ModuleType(f"old_{Path(path).stem}")
    exec(compile(src, f"{rev}:{path}", "exec"), module.__dict__)
    return module


def main() -> int:
    """Time the old and the new path in turns; print medians and the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="nuScenes-layout dataset (its train split)")
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--init", help="perception weights (their architecture, e.g. the keypoint head)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--old-rev", default="6c38e7a", help="git revision of the old path")
    ap.add_argument("--streaming", action="store_true", help="streaming inference frames instead of training steps")
    args = ap.parse_args()

    import torch

    import vip3d.criterion
    import vip3d.model.detr3d_head as detr3d_head
    from vip3d.config import get_preset
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset, collate_clips
    from vip3d.inference import StreamingInference
    from vip3d.model import build_model

    torch.set_num_threads(args.threads)
    paths = {"new": (detr3d_head.sample_multiview, vip3d.criterion.heatmap_targets),
             "old": (old_module(args.old_rev, "vip3d/model/detr3d_head.py").sample_multiview,
                     old_module(args.old_rev, "vip3d/model/image_aux.py").heatmap_targets)}

    def use(name):
        detr3d_head.sample_multiview, vip3d.criterion.heatmap_targets = paths[name]

    cfg = get_preset(args.preset)
    if args.init:
        from vip3d.train import with_perception_of
        from vip3d.weights import init_from_perception, read_weights
        cfg = with_perception_of(cfg, read_weights(args.init)[1])
    tc = cfg.train
    models = {}
    for name in paths:
        torch.manual_seed(0)
        model = build_model(cfg.model).train()
        if args.init:
            init_from_perception(model, args.init)
        models[name] = model
    if args.streaming:
        for model in models.values():
            model.eval()
        data = ClipDataset(args.data, "train", replace(cfg.data, clip_len=1, augment=False), seed=0)
        items = [collate_clips([data[(i % len(data), 0)]]).frames[0] for i in range(args.rounds + 3)]
        streams = {k: StreamingInference(m, cfg) for k, m in models.items()}

        def run(name, frame):
            streams[name].step(frame)
            return None
    else:
        data = ClipDataset(args.data, "train", cfg.data, seed=0)
        items = [collate_clips([data[(i % len(data), 0)]]) for i in range(args.rounds + 1)]
        crits = {k: build_criterion(tc.loss, m) for k, m in models.items()}
        opts = {k: torch.optim.AdamW(m.parameters(), lr=tc.lr) for k, m in models.items()}
        old = models["old"]  # the old layout: channels-last in every mode
        for part in (old.backbone, old.fpn, old.image_aux):
            if part is not None:
                part.to(memory_format=torch.channels_last)
        old.image_layout = torch.channels_last

        def run(name, clip):
            torch.manual_seed(1)  # the same track-erasing draws for both
            loss = crits[name](models[name], clip, tc.track_erase)
            opts[name].zero_grad(set_to_none=True)
            loss.total.backward()
            torch.nn.utils.clip_grad_norm_(models[name].parameters(), tc.grad_clip_norm)
            opts[name].step()
            return loss

    warm = 3 if args.streaming else 1
    for item in items[:warm]:
        for name in paths:
            use(name)
            loss = run(name, item)
            if loss is not None and item is items[0]:
                print(f"{name} first step: loss {float(loss.total.detach()):.6f} "
                      + " ".join(f"{k} {v:.5f}" for k, v in sorted(loss.terms.items())))
    times = {name: [] for name in paths}
    for item in items[warm:]:
        for name in paths:
            use(name)
            t = time.perf_counter()
            run(name, item)
            times[name].append(time.perf_counter() - t)
    use("new")
    what = "streaming frame" if args.streaming else "training step"
    print(f"{args.preset}{' from ' + args.init if args.init else ''}, {what}, {args.threads} thread(s), "
          f"{len(times['new'])} rounds")
    for name, ts in times.items():
        print(f"{name}: median {statistics.median(ts):.3f} s  ({' '.join(f'{t:.2f}' for t in ts)})")
    ratios = [n / o for n, o in zip(times["new"], times["old"])]
    print(f"new / old: {statistics.median(ratios):.2f} (median of per-round ratios), "
          f"{statistics.median(times['new']) / statistics.median(times['old']):.2f} (ratio of medians)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
