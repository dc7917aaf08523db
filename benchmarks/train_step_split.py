"""Benchmark: where a training step of a preset goes (backbone, FPN, image head, the rest).

A full step (forward, loss, backward, AdamW) runs on real clips of a dataset; the image parts then run
alone, forward and backward, on random images of the same shape, a frame (its clips' cameras) at a
time as in training, as many frames as a step holds. The rest (DETR3D decoder, tracker, map,
trajectories, loss, optimiser) is the step minus the image parts. Medians over the timed steps.

    .venv/bin/python benchmarks/train_step_split.py --data DIR [--preset cpu-small] [--threads 2]
"""
from __future__ import annotations

import argparse
import statistics
import time


def _median_s(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> int:
    """Time a preset's training step and its image parts; print the split."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="nuScenes-layout dataset (its train split)")
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=6, help="timed steps (after 2 warm-up steps)")
    args = ap.parse_args()

    import torch

    from vip3d.config import get_preset
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset, collate_clips
    from vip3d.model import build_model
    from vip3d.model.image_aux import camera_rays
    from vip3d.model.precision import image_autocast

    torch.set_num_threads(args.threads)
    cfg = get_preset(args.preset)
    tc = cfg.train
    data = ClipDataset(args.data, "train", cfg.data, seed=0)
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    criterion = build_criterion(tc.loss, model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr)
    clips = [collate_clips([data[(i % len(data), 0)] for i in range(k, k + tc.batch_size)])
             for k in range(0, (args.steps + 2) * tc.batch_size, tc.batch_size)]
    it = iter(clips)

    def step():
        loss = criterion(model, next(it), tc.track_erase)
        optimizer.zero_grad(set_to_none=True)
        loss.total.backward()
        optimizer.step()

    step()  # the first of two warm-up steps (_median_s runs the second)
    step_s = _median_s(step, args.steps)

    frame = clips[0].frames[0]
    b, n = frame.images.shape[:2]
    frames = cfg.data.clip_len  # frames per step, each of b clips x n cameras
    cpu = torch.device("cpu")
    images = torch.randn(b * n, *frame.images.shape[2:])
    with torch.no_grad(), image_autocast(cfg.model.image_precision, cpu):
        feats = [f.float() for f in model.backbone(images)]
        levels = [f.float() for f in model.fpn(feats)]
    feats = [f.requires_grad_() for f in feats]
    finest = levels[0].detach().reshape(b, n, *levels[0].shape[1:]).requires_grad_()
    rays = camera_rays(frame.ego_to_image, tuple(frame.images.shape[-2:]), tuple(finest.shape[-2:]))

    def run(fn):
        def go():
            for _ in range(frames):
                with image_autocast(cfg.model.image_precision, cpu):
                    outs = fn()
                sum(o.float().square().mean() for o in outs).backward()
        return go

    parts = {"backbone": run(lambda: model.backbone(images)),
             "FPN": run(lambda: model.fpn(feats))}
    if model.image_aux is not None:
        parts["image head"] = run(lambda: (lambda o: (o.heat, o.depth, o.offset))(model.image_aux(finest, rays)))
    times = {k: _median_s(fn, args.steps) for k, fn in parts.items()}
    print(f"{args.preset}: {frames} frames of {b} clip(s) x {n} cameras of {tuple(frame.images.shape[-2:])} per step, "
          f"{args.threads} threads")
    print(f"{'part':<42}{'s':>8}{'share':>8}")
    for k, t in times.items():
        print(f"{k + ' (forward + backward)':<42}{t:8.3f}{t / step_s:8.0%}")
    rest = step_s - sum(times.values())
    print(f"{'the rest (decoder, tracker, loss, AdamW)':<42}{rest:8.3f}{rest / step_s:8.0%}")
    print(f"{'training step':<42}{step_s:8.3f}{1:8.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
