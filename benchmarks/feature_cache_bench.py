"""Benchmark: training steps per second with the backbone + FPN frozen and cached, against full fine-tuning.

Three copies of one model, initialised from the same perception weights, take turns on the same
clips in one process (so the machine's load falls on all alike): "full" trains everything (today's
`vip3d train --init W`), "frozen" leaves the backbone and FPN out of the gradient but still runs
them (`--freeze-backbone`), "cached" reads their features from a warm ``FeatureCache`` (`--feature-cache DIR`). Medians
over the timed rounds; the cache's size on disk per frame, and per scene of 40 keyframes with
both flips.

    python benchmarks/feature_cache_bench.py --data DIR --init weights/perception-cpu-small.pt [--cache /tmp/fc]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time


def main() -> int:
    """Time the three ways of training a later stage; print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="nuScenes-layout dataset (its train split)")
    ap.add_argument("--init", required=True, help="perception weights the three copies start from")
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=5, help="timed rounds (one step of each copy per round)")
    ap.add_argument("--cache", help="cache folder (default: a temporary one, removed after)")
    args = ap.parse_args()

    import torch

    from vip3d.config import get_preset
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset, collate_clips
    from vip3d.feature_cache import freeze_backbone
    from vip3d.model import build_model
    from vip3d.train import with_perception_of
    from vip3d.weights import init_from_perception, read_weights

    torch.set_num_threads(args.threads)
    cfg = with_perception_of(get_preset(args.preset), read_weights(args.init)[1])
    tc = cfg.train
    data = ClipDataset(args.data, "train", cfg.data, seed=0)
    clips = [collate_clips([data[(i % len(data), 0)]]) for i in range(args.rounds + 1)]
    tmp = tempfile.TemporaryDirectory(prefix="feature_cache_bench.") if args.cache is None else None
    root = args.cache or tmp.name

    runs = {}
    for name in ("full", "frozen", "cached"):
        torch.manual_seed(0)
        model = build_model(cfg.model).train()
        init_from_perception(model, args.init)
        cache = None
        if name == "frozen":  # `vip3d train --freeze-backbone`
            freeze_backbone(model)
        elif name == "cached":
            cache = freeze_backbone(model, root)
        optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=tc.lr)
        runs[name] = (model, build_criterion(tc.loss, model), optimizer, cache)

    def step(name, clip):
        model, criterion, optimizer, _ = runs[name]
        loss = criterion(model, clip, tc.track_erase)
        optimizer.zero_grad(set_to_none=True)
        loss.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip_norm)
        optimizer.step()

    cache = runs["cached"][3]
    t = time.perf_counter()
    for clip in clips:  # warm the cache (and every copy) with each clip once
        step("cached", clip)
    fill_s = (time.perf_counter() - t) / len(clips)
    for name in ("full", "frozen"):
        step(name, clips[0])
    times = {name: [] for name in runs}
    for clip in clips[1:]:
        for name in runs:
            t = time.perf_counter()
            step(name, clip)
            times[name].append(time.perf_counter() - t)
    frames = cache.misses
    per_frame = cache.size_bytes() / max(frames, 1)
    full_s = statistics.median(times["full"])
    print(f"{args.preset} from {args.init}, {args.threads} thread(s); medians of {args.rounds} rounds")
    print(f"{'stage':<34}{'s/step':>8}{'steps/s':>9}{'speed-up':>10}")
    for name, label in (("full", "full fine-tuning"), ("frozen", "backbone + FPN frozen, run"),
                        ("cached", "backbone + FPN frozen, cached")):
        s = statistics.median(times[name])
        print(f"{label:<34}{s:8.3f}{1 / s:9.2f}{full_s / s:9.2f}x")
    print(f"{'cached, first visit (fills)':<34}{fill_s:8.3f}")
    print(f"cache: {frames} frames, {per_frame / 1e6:.1f} MB per frame (six cameras, float16); "
          f"{40 * 2 * per_frame / 1e9:.2f} GB per 40-keyframe scene with both flips")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
