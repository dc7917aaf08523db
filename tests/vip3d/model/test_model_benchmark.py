"""Benchmarks (opt-in: --run-benchmark -s): cpu-small training step, data share, memory, streaming fps."""
import json
import resource
import sys
import time
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.config import CPU_SMALL  # noqa: E402
from vip3d.data.dataset import scene_frames  # noqa: E402
from vip3d.inference import StreamingInference  # noqa: E402
from vip3d.model import build_model  # noqa: E402
from vip3d.train import TrainRun, train  # noqa: E402


@pytest.mark.benchmark
@pytest.mark.parametrize("threads", [1, 2])
def test_cpu_small_training_step_and_streaming_fps(tmp_path, threads):
    torch.set_num_threads(threads)
    root = make_fake_nuscenes(tmp_path / "ds", num_scenes=2, num_samples=8)  # 200x112 = cpu-small's size
    steps = 12
    summary = train(TrainRun(root, CPU_SMALL, tmp_path / "run", max_steps=steps))
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()][2:]  # warm
    step_s = sum(r["step_s"] for r in rows) / len(rows)
    data_share = sum(r["data_s"] for r in rows) / sum(r["step_s"] for r in rows)
    model = build_model(CPU_SMALL.model).eval()
    stream = StreamingInference(model, CPU_SMALL)
    frames = list(scene_frames(root, "train", CPU_SMALL.data))
    stream.step(frames[0])  # warm-up
    t = time.perf_counter()
    for f in frames[1:]:
        stream.step(f)
    fps = (len(frames) - 1) / (time.perf_counter() - t)
    for branch in model.head.cls_branches:  # worst case: every query scores 1 -> 100 live tracks + 100 newborns
        torch.nn.init.constant_(branch[-1].bias, 10.0)
    stream.reset()
    stream.step(frames[0])
    t = time.perf_counter()
    for f in frames[1:]:
        stream.step(f)
    fps_full = (len(frames) - 1) / (time.perf_counter() - t)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    params = sum(p.numel() for p in model.parameters())
    print(f"\n[{threads} thread(s)] cpu-small: {params / 1e6:.2f} M parameters; train step (B=1 clip of 3 frames x 6 cameras, "
          f"200x112) {step_s:.3f} s, data loading {100 * data_share:.1f}% of it; "
          f"streaming {fps:.2f} frames/s untrained (no tracks), {fps_full:.2f} with {CPU_SMALL.model.tracker.max_tracks} tracks (6 cameras, B=1); peak RSS {peak_mb:.0f} MB; summary {summary['mean_step_s']:.3f} s/step")
    assert fps > 0


@pytest.mark.benchmark
def test_bfloat16_image_convolutions_against_float32(tmp_path):
    """Training step and streaming frame of cpu-small with float32 and bfloat16 image convolutions,
    alternated in one run (same weights, same clips), and their ratio."""
    from dataclasses import replace

    from vip3d.config import ImagePrecision
    from vip3d.criterion import build_criterion
    from vip3d.data.dataset import ClipDataset, collate_clips
    from vip3d.model.precision import cpu_has_bf16_units

    torch.set_num_threads(2)
    root = make_fake_nuscenes(tmp_path / "ds", num_scenes=2, num_samples=8)
    clips = [collate_clips([c]) for c in list(ClipDataset(root, "train", CPU_SMALL.data))[:4]]
    frames = list(scene_frames(root, "train", CPU_SMALL.data))
    torch.manual_seed(0)
    model = build_model(CPU_SMALL.model).train()
    crit = build_criterion(CPU_SMALL.train.loss, model)
    opt = torch.optim.SGD(model.parameters(), lr=0.0)  # the same weights for both formats
    times = {p: {"step": [], "frame": []} for p in (ImagePrecision.FLOAT32, ImagePrecision.BFLOAT16)}
    for rep in range(4):
        for precision in times:
            model.cfg = replace(model.cfg, image_precision=precision)
            model.train()
            for clip in clips:
                t = time.perf_counter()
                loss = crit(model, clip)
                opt.zero_grad()
                loss.total.backward()
                opt.step()
                times[precision]["step"].append(time.perf_counter() - t)
            stream = StreamingInference(model.eval(), CPU_SMALL)
            for f in frames:
                t = time.perf_counter()
                stream.step(f)
                times[precision]["frame"].append(time.perf_counter() - t)
    med = {p: {k: float(torch.tensor(v[len(v) // 4:]).median()) for k, v in d.items()} for p, d in times.items()}
    f32, bf16 = med[ImagePrecision.FLOAT32], med[ImagePrecision.BFLOAT16]
    print(f"\ncpu-small, 2 threads, bf16 units: {cpu_has_bf16_units()}; train step float32 {f32['step']:.3f} s, "
          f"bfloat16 {bf16['step']:.3f} s ({f32['step'] / bf16['step']:.2f}x); streaming frame float32 "
          f"{1e3 * f32['frame']:.0f} ms, bfloat16 {1e3 * bf16['frame']:.0f} ms ({f32['frame'] / bf16['frame']:.2f}x)")
    assert f32["step"] > 0 and bf16["step"] > 0
