"""Evaluation time for a split of realistic size, and where it goes (opt-in: --run-benchmark -s).

A SimScenes val split has ~10 scenes x 40 keyframes; with ~30 vehicles / pedestrians per keyframe and a
tracker reporting ~40 boxes, that is what this times, metric by metric (vip3d.evaluate calls the same
functions per sample), plus one end-to-end `evaluate` on the fake dataset stretched to 40 keyframes.
"""
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))


def _scene(rng, frames=40, agents=30, preds=40, k=6, t=12):
    start = rng.uniform(-40, 40, (agents, 2))
    vel = rng.normal(0, 3, (agents, 2))
    out = []
    for f in range(frames):
        gt = start + 0.5 * f * vel
        fut = gt[:, None] + 0.5 * np.arange(1, t + 1)[None, :, None] * vel[:, None]
        n_true = min(agents, preds - 10)
        p = np.concatenate([gt[:n_true] + rng.normal(0, 0.5, (n_true, 2)), rng.uniform(-50, 50, (preds - n_true, 2))])
        trajs = np.concatenate([fut[:n_true, None] + rng.normal(0, 1.0, (n_true, k, t, 2)),
                                rng.uniform(-50, 50, (preds - n_true, k, t, 2))])
        out.append((gt, fut, p, trajs, rng.random(preds)))
    return out


@pytest.mark.benchmark
def test_evaluation_time_by_metric(capsys):
    from vip3d.metrics.detection import DetectionSample, mean_average_precision
    from vip3d.metrics.epa import epa_frame
    from vip3d.metrics.tracking import (TrackingFrame, average_track_scores, interpolate_tracks,
                                        tracking_metrics)

    rng = np.random.default_rng(0)
    scenes = [_scene(rng) for _ in range(10)]
    t0 = time.perf_counter()
    for sc in scenes:
        for gt, fut, p, trajs, _ in sc:
            epa_frame(p, trajs, gt, fut, np.ones(fut.shape[:2], bool))
    t_epa = time.perf_counter() - t0
    t0 = time.perf_counter()
    mean_average_precision({"vehicle": [DetectionSample(p, s, gt) for sc in scenes for gt, _, p, _, s in sc]})
    t_det = time.perf_counter() - t0
    t0 = time.perf_counter()
    track_scenes = []
    for sc in scenes:
        frames = [TrackingFrame.build(np.arange(len(gt)), gt, np.arange(len(p)), p, s) for gt, _, p, _, s in sc]
        track_scenes.append(interpolate_tracks(average_track_scores(frames), [i * 500_000 for i in range(len(sc))]))
    tracking_metrics(track_scenes)
    t_track = time.perf_counter() - t0
    with capsys.disabled():
        print(f"\n10 scenes x 40 keyframes, 30 GT / 40 predicted agents per keyframe, one class: "
              f"EPA+minADE/minFDE/MR {t_epa:.2f} s, mAP (4 thresholds) {t_det:.2f} s, "
              f"AMOTA/AMOTP/IDS (40 recall levels) {t_track:.2f} s")


@pytest.mark.benchmark
def test_evaluate_end_to_end_time(tmp_path, capsys):
    from fake_nuscenes import make_fake_nuscenes
    from test_evaluate import results_from_gt

    from vip3d.data.ground_truth import GroundTruth
    from vip3d.evaluate import EvalConfig, evaluate

    root = make_fake_nuscenes(tmp_path / "ds", num_scenes=3, num_samples=40)
    t0 = time.perf_counter()
    gt = GroundTruth(root)
    t_load = time.perf_counter() - t0
    res = results_from_gt(gt, extra_fp=True)
    m = evaluate(res, gt, "val", EvalConfig())
    with capsys.disabled():
        print(f"\nfake dataset, val = 2 scenes x 40 keyframes x 6 agents: load {t_load:.2f} s, " +
              ", ".join(f"{k} {v:.2f}" for k, v in m["time_s"].items()))
