"""Shared set-up of the viz tests: the fake dataset (tests/vip3d/fake_nuscenes.py) and a results file.

Scene 0 of the fake dataset is easy to compute by hand: the ego starts at global (600, 1200) heading
east (+x) at 5 m/s, so at keyframe k the ego frame is the global frame shifted by (600 + 2.5 k, 1200).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/vip3d, for fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

NUM_SAMPLES = 4
IMAGE_WH = (200, 112)
CAR_TRACK, PED_TRACK = "7", "3"


def fake_dataset(root: Path) -> Path:
    """One scene of 4 keyframes, 200x112 images, with cues."""
    return make_fake_nuscenes(root, num_scenes=1, num_samples=NUM_SAMPLES, image_wh=IMAGE_WH)


def fake_results(root: Path, path: Path) -> Path:
    """Per keyframe: the car ahead 0.5 m east of its truth (3 modes), the pedestrian (3 modes), one
    low-score ghost (0.1, below the default threshold). Global frame, straight-line futures."""
    tables = root / "v1.0-fake"
    samples = json.loads((tables / "sample.json").read_text())
    results = {}
    for k, s in enumerate(samples):
        car = (610.5 + 2.0 * k, 1200.0)
        ped = (615.0, 1194.0 + 0.5 * k)
        def rec(xy, size, name, score, tid, step):
            trajs = [[[xy[0] + step[m][0] * (t + 1), xy[1] + step[m][1] * (t + 1)] for t in range(12)]
                     for m in range(3)]
            return {"sample_token": s["token"], "translation": [xy[0], xy[1], 0.8], "size": size,
                    "rotation": [1.0, 0.0, 0.0, 0.0], "velocity": [0.0, 0.0], "detection_name": name,
                    "detection_score": score, "tracking_id": tid, "tracking_name": name,
                    "tracking_score": score, "trajectories": trajs, "trajectory_scores": [0.6, 0.3, 0.1]}
        results[s["token"]] = [
            rec(car, [1.9, 4.5, 1.6], "vehicle", 0.9, CAR_TRACK, [(2.0, 0.0), (2.0, 0.5), (2.0, -0.5)]),
            rec(ped, [0.6, 0.7, 1.75], "pedestrian", 0.8, PED_TRACK, [(0.0, 0.5), (0.3, 0.5), (-0.3, 0.5)]),
            rec((630.0, 1210.0), [1.9, 4.5, 1.6], "vehicle", 0.1, "99", [(1.0, 0.0)] * 3),
        ]
    path.write_text(json.dumps({"meta": {"method": "test"}, "results": results}))
    return path
