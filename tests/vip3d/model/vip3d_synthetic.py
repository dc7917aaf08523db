"""Synthetic FrameBatch / ClipBatch for model tests: nuScenes rig, straight-moving agents, two lanes.

Agents move at constant velocity in the global frame; the ego drives along global +x at
``ego_speed_mps``, so every frame's ego-frame ground truth is exact and hand-computable.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import torch

from vip3d.data.batch import ClipBatch, FrameBatch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/vip3d: fake_nuscenes
from fake_nuscenes import RIG  # noqa: E402,F401  (the same DESIGN.md calibration as the fake dataset)

#: default agents: instance -> (label, x0, y0 [m, global at t=0], yaw, vx, vy, frames present or None = all)
AGENTS = {
    3: (0, 12.0, 0.5, 0.0, 4.0, 0.0, None),
    7: (0, 20.0, -6.0, math.pi / 2, 0.0, 2.0, None),
    9: (1, -8.0, 5.0, 0.0, 1.0, 0.0, (0, 1)),
}


def camera(name: str, hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """(K (3, 3) at image size hw, T_ego_cam (4, 4)) of a nuScenes-placed camera."""
    f, cx, cy, t, yaw_deg = RIG[name]
    sx, sy = hw[1] / 1600.0, hw[0] / 900.0
    K = torch.tensor([[f * sx, 0.0, cx * sx], [0.0, f * sy, cy * sy], [0.0, 0.0, 1.0]], dtype=torch.float64)
    a = math.radians(yaw_deg)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 0] = torch.tensor([math.sin(a), -math.cos(a), 0.0])  # image right
    T[:3, 1] = torch.tensor([0.0, 0.0, -1.0])  # image down
    T[:3, 2] = torch.tensor([math.cos(a), math.sin(a), 0.0])  # optical axis
    T[:3, 3] = torch.tensor(t)
    return K, T


def make_frame(k: int, hw=(64, 112), agents=AGENTS, ego_speed_mps: float = 2.0, seed: int = 0,
               max_agents: int = 4, future_steps: int = 12, dt_s: float = 0.5) -> FrameBatch:
    """Keyframe ``k`` (B = 1): ego at (ego_speed * k * dt, 0) heading +x, images seeded noise."""
    n = len(RIG)
    ks, ts = zip(*(camera(name, hw) for name in RIG))
    K, T = torch.stack(ks), torch.stack(ts)
    e2i = K @ torch.linalg.inv(T)[:, :3]
    ego_x = ego_speed_mps * k * dt_s
    T_ge = torch.eye(4, dtype=torch.float64)
    T_ge[0, 3] = ego_x + 1000.0  # km-scale global coordinates, like a real map
    boxes = torch.zeros(max_agents, 9)
    labels = torch.zeros(max_agents, dtype=torch.long)
    inst = torch.zeros(max_agents, dtype=torch.long)
    valid = torch.zeros(max_agents, dtype=torch.bool)
    fut = torch.zeros(max_agents, future_steps, 2)
    fut_ok = torch.zeros(max_agents, future_steps, dtype=torch.bool)
    cues = torch.zeros(max_agents, 3, dtype=torch.long)  # vehicles: indicator iid % 4, brake iid % 2
    cues_valid = torch.zeros(max_agents, 3, dtype=torch.bool)
    row = 0
    for iid, (label, x0, y0, yaw, vx, vy, present) in agents.items():
        if present is not None and k not in present:
            continue
        x, y = x0 + vx * k * dt_s - ego_x, y0 + vy * k * dt_s
        boxes[row] = torch.tensor([x, y, 0.8, 1.9 if label == 0 else 0.6, 4.5 if label == 0 else 0.7,
                                   1.6, yaw, vx - 0.0, vy])
        labels[row], inst[row], valid[row] = label, iid, True
        if label == 0:
            cues[row, :2] = torch.tensor([iid % 4, iid % 2])
            cues_valid[row, :2] = True
        else:
            cues_valid[row, 2] = True  # head ahead
        steps = torch.arange(1, future_steps + 1, dtype=torch.float32) * dt_s
        fut[row, :, 0] = x + vx * steps
        fut[row, :, 1] = y + vy * steps
        fut_ok[row] = True
        row += 1
    gen = torch.Generator().manual_seed(seed * 1000 + k)
    lane_x = torch.linspace(-20.0, 20.0, 11)
    lanes = []
    for lane_y in (0.0, 3.5):
        pts = torch.stack([lane_x - ego_x % 4.0, torch.full_like(lane_x, lane_y)], dim=-1)
        lanes.append(torch.cat([pts[:-1], pts[1:], torch.tensor([1.0, 0.0, 0.0, float(len(lanes))]).expand(10, 4)], -1))
    return FrameBatch(
        images=torch.randn(1, n, 3, *hw, generator=gen), intrinsics=K.float()[None], T_ego_cam=T.float()[None],
        ego_to_image=e2i.float()[None], T_global_ego=T_ge.float()[None],
        timestamp_s=torch.tensor([100.0 + k * dt_s], dtype=torch.float64),
        gt_boxes=boxes[None], gt_labels=labels[None], gt_instance=inst[None], gt_valid=valid[None],
        gt_future=fut[None], gt_future_valid=fut_ok[None],
        gt_past=torch.zeros(1, max_agents, 4, 2), gt_past_valid=torch.zeros(1, max_agents, 4, dtype=torch.bool),
        gt_cues=cues[None], gt_cues_valid=cues_valid[None],
        map_polylines=torch.stack(lanes)[None], map_valid=torch.ones(1, 2, 10, dtype=torch.bool),
        sample_token=[f"tok{k}"], scene_name=["synthetic"])


def make_clip(start: int = 0, length: int = 3, **kw) -> ClipBatch:
    """Frames start .. start + length - 1 of the synthetic scene (B = 1)."""
    return ClipBatch([make_frame(k, **kw) for k in range(start, start + length)])
