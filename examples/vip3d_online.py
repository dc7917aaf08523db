"""Run a trained ViP3D online on a simscenes gymnasium environment and score what it predicts
against what the agents then do.

    python examples/vip3d_online.py --checkpoint run/checkpoint.pt --town Intersection --steps 30 --out score.json

The environment renders the six cameras at 400x225 (the datasets' size); each observation goes
through the same JPEG encoding and resize a dataset frame goes through (simscenes' writer,
vip3d.data.images.load_image), so the model sees what it would see on disk, without a dataset on
disk. Frames go to `vip3d.inference.StreamingInference` one at a time. The ego drives its route
with highway-env's meta-actions (IDLE, SLOWER when something is close ahead). After the episode
every frame's predictions are scored with vip3d.metrics.epa against the agents' positions at the
next 12 keyframes (6 s; agents whose future runs past the episode count only where it is known).

Any vip3d checkpoint works, including the shipped perception weights (weights/*.pt: detection and
tracking trained, the trajectory decoder not). Needs `simscenes` and `vip3d` (this file is
neither, so it may import both).
"""
from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import simscenes  # noqa: F401  (registers simscenes/<Town>-v0)
from simscenes.env import ENV_IDS
from simscenes.hdmap import town_to_hd_map
from simscenes.writer.config import WriterConfig
from simscenes.writer.scene_writer import encode_jpeg
from vip3d.data.batch import FrameBatch
from vip3d.data.config import MEAN_RGB, STD_RGB
from vip3d.data.images import ego_to_image, load_image, normalise, scale_intrinsics, to_channels_first
from vip3d.data.maps import map_pieces, polylines_near
from vip3d.errors import UserError
from vip3d.inference import StreamingInference, load_checkpoint
from vip3d.jsonable import jsonable
from vip3d.metrics.epa import EPACounts, epa_frame

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "weights" / "perception-cpu-small.pt"
TOWNS = {env_id.split("/")[1].split("-")[0]: env_id for env_id in ENV_IDS}  # "Intersection" -> id
CLASSES = ("vehicle", "pedestrian")


def frame_from_observation(obs: dict, env, data_cfg, pieces, index: int, scene: str) -> FrameBatch:
    """A FrameBatch (B = 1) from the environment's observation, prepared as a dataset frame is."""
    u = env.unwrapped
    quality = WriterConfig().jpeg_quality
    names = u.rig.names
    images, Ks, Ts = [], [], []
    for channel in data_cfg.cameras:
        cam = u.rig[channel]
        rgb = obs["images"][names.index(channel)]
        jpeg = io.BytesIO(encode_jpeg(rgb, quality))  # the bytes a dataset would hold
        images.append(load_image(jpeg, data_cfg.image_hw, crop_rows=data_cfg.crop_rows))
        Ks.append(scale_intrinsics(cam.K, (cam.width, cam.height), data_cfg.image_hw, data_cfg.crop_rows))
        Ts.append(cam.T_ego_cam)
    T_global_ego = u.T_global_ego
    polylines, map_valid = polylines_near(pieces, T_global_ego, data_cfg.map_radius_m, data_cfg.max_polylines)
    f32 = lambda x: torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None]  # noqa: E731
    T, Tp = data_cfg.future_steps, data_cfg.past_steps
    zeros = lambda *shape, dtype=torch.float32: torch.zeros((1, *shape), dtype=dtype)  # noqa: E731
    return FrameBatch(
        images=normalise(to_channels_first(np.stack(images)), MEAN_RGB, STD_RGB)[None],
        intrinsics=f32(np.stack(Ks)), T_ego_cam=f32(np.stack(Ts)),
        ego_to_image=f32(np.stack([ego_to_image(k, t) for k, t in zip(Ks, Ts)])),
        T_global_ego=f32(T_global_ego), timestamp_s=torch.tensor([u.t_s], dtype=torch.float64),
        # no ground truth goes in: inference reads none
        gt_boxes=zeros(1, 9), gt_labels=zeros(1, dtype=torch.int64), gt_instance=zeros(1, dtype=torch.int64),
        gt_valid=zeros(1, dtype=torch.bool), gt_future=zeros(1, T, 2), gt_future_valid=zeros(1, T, dtype=torch.bool),
        gt_past=zeros(1, Tp, 2), gt_past_valid=zeros(1, Tp, dtype=torch.bool),
        gt_cues=zeros(1, 3, dtype=torch.int64), gt_cues_valid=zeros(1, 3, dtype=torch.bool),
        map_polylines=f32(polylines), map_valid=torch.from_numpy(map_valid)[None],
        sample_token=[f"{scene}-{index:03d}"], scene_name=[scene])


def scripted_action(obs: dict) -> int:
    """SLOWER (4) when an agent is within 12 m ahead in the ego's corridor, else IDLE (1)."""
    a = obs["agents"][obs["agents_valid"].astype(bool)]
    ahead = (a[:, 0] > 0) & (a[:, 0] < 12.0) & (np.abs(a[:, 1]) < 2.0)
    return 4 if ahead.any() else 1


def to_global(T_global_ego: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(..., 2) ego-frame xy -> global xy."""
    return np.asarray(xy, dtype=np.float64) @ T_global_ego[:2, :2].T + T_global_ego[:2, 3]


def class_index(category: str) -> int | None:
    """0 vehicle, 1 pedestrian, None for anything else (cones, barriers)."""
    return 0 if category.startswith("vehicle.") else 1 if category.startswith("human.pedestrian") else None


def score(keyframes, predictions, future_steps: int, gt_range_m: float) -> dict[str, EPACounts]:
    """EPA counts per class over all frames: predictions[k] = (labels, centres (N, 2), trajectories
    (N, K, T, 2)), global frame; ground truth from the episode's keyframes (positions at k+1..k+T)."""
    track = {}  # instance id -> {keyframe index: global xy}
    for k, kf in enumerate(keyframes):
        for a in kf.agents:
            track.setdefault(a.instance_id, {})[k] = np.asarray(a.translation[:2], dtype=np.float64)
    counts = {c: EPACounts() for c in CLASSES}
    for k, (labels, centres, trajs) in enumerate(predictions):
        T_ego = np.linalg.inv(keyframes[k].T_global_ego)
        for c, name in enumerate(CLASSES):
            gt = [a for a in keyframes[k].agents if class_index(a.category) == c
                  and np.abs(T_ego[:2, :2] @ a.translation[:2] + T_ego[:2, 3]).max() <= gt_range_m]
            gt_xy = np.array([a.translation[:2] for a in gt]).reshape(-1, 2)
            fut = np.zeros((len(gt), future_steps, 2))
            fut_ok = np.zeros((len(gt), future_steps), bool)
            for i, a in enumerate(gt):
                for j in range(future_steps):
                    p = track[a.instance_id].get(k + 1 + j)
                    if p is None:
                        break  # the agent left (or the episode ended): no later step counts
                    fut[i, j], fut_ok[i, j] = p, True
            sel = labels == c
            counts[name] = counts[name] + epa_frame(centres[sel], trajs[sel], gt_xy, fut, fut_ok)
    return counts


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    model, cfg = load_checkpoint(args.checkpoint)
    env = gym.make(TOWNS[args.town], config={"observation": {"camera_scale": 0.25, "lanes": False},
                                             "action": {"type": "DiscreteMetaAction"},
                                             "duration_s": args.steps * 0.5 + 1.0})
    obs, info = env.reset(seed=args.seed)
    u = env.unwrapped
    hd_map = json.loads(json.dumps(jsonable(town_to_hd_map(u.town))))
    pieces = map_pieces(hd_map, cfg.data.map_resolution_m, cfg.data.vectors_per_polyline, u.town.name)
    stream = StreamingInference(model, cfg)
    scene = f"{u.town.name}-episode-{args.seed}"
    predictions = []
    for k in range(args.steps + 1):
        pred = stream.step(frame_from_observation(obs, env, cfg.data, pieces, k, scene))
        T = u.T_global_ego
        predictions.append((pred.labels.numpy(), to_global(T, pred.boxes[:, :2].numpy()),
                            to_global(T, pred.trajectories.numpy())))
        if k == args.steps:
            break
        obs, _, terminated, truncated, info = env.step(scripted_action(obs))
        if terminated or truncated:
            break
    counts = score(u.keyframes, predictions, cfg.data.future_steps, cfg.data.gt_range_m)
    result = {"town": u.town.name, "seed": args.seed, "frames": len(predictions), "checkpoint": str(args.checkpoint),
              "outcome": {k: info[k] for k in ("crashed", "offroad", "arrived")},
              "predicted_per_frame": float(np.mean([len(p[0]) for p in predictions])),
              "per_class": {c: {"epa": n.epa(), "min_ade_m": n.min_ade, "min_fde_m": n.min_fde,
                                "miss_rate": n.miss_rate,
                                "gt_with_full_future": n.num_gt, "hits": n.num_hit, "false_positives": n.num_fp,
                                "predicted": n.num_pred} for c, n in counts.items()}}
    return result


def _no_nan(obj):
    """NaN (a metric with nothing to average) -> None, so the file is strict JSON."""
    if isinstance(obj, dict):
        return {k: _no_nan(v) for k, v in obj.items()}
    if isinstance(obj, float) and obj != obj:
        return None
    return obj


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT,
                   help="vip3d checkpoint or perception weights (default: the shipped weights/perception-cpu-small.pt)")
    p.add_argument("--town", choices=sorted(TOWNS), default="Intersection")
    p.add_argument("--steps", type=int, default=30, help="policy steps of 0.5 s (default 30: 15 s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--out", type=Path, default=None, help="also write the scores to this JSON file")
    args = p.parse_args(argv)
    if args.steps < 1:
        print("vip3d_online: error: --steps must be at least 1", file=sys.stderr)
        return 2
    try:
        result = run(args)
    except UserError as err:
        print(f"vip3d_online: error: {err}", file=sys.stderr)
        return 2
    text = json.dumps(_no_nan(result), indent=2, allow_nan=False)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
