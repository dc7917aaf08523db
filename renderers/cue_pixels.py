"""Which pixels of a rendered camera frame show an agent's cue parts: its lamps and its head.

The renderer draws a whole agent under one instance id, so the parts are told apart in 3D: each
pixel of the agent is lifted back to its surface point with the depth image (pixel centres,
OpenCV camera axes) and tested against the part's axis-aligned bounds in the part's own frame
(a lamp box in the agent's box frame; the head in its turned head frame), widened by a tolerance
that grows with depth like the depth image's own error (24-bit buffer, near plane 0.1 m: one step
is z^2 * 6e-7 m, 1.5 mm at 50 m). That is exact wherever no other visible surface of the agent
comes closer to those bounds than the tolerance: lamps are closed boxes (what another part has
inside one is hidden) 1-2 cm apart within a cluster, and a pedestrian's body stays 2 cm below its
head.
"""
from __future__ import annotations

import numpy as np

from renderers.assets import AgentAsset, agent_pose, head_pose
from renderers.rig import Camera
from renderers.types import AgentVisual

TOL_M = 0.001  # [m] tolerance at zero depth
TOL_PER_M2 = 1.2e-6  # [1/m] tolerance growth with depth^2: two steps of the 24-bit depth buffer


def surface_points(depth: np.ndarray, camera: Camera, T_global_ego: np.ndarray) -> np.ndarray:
    """(H, W, 3) global surface point [m] of each pixel centre from a depth image (NaN where empty)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(camera.K).T  # (H, W, 3), z = 1
    pts_cam = rays * np.where(depth > 0, depth, np.nan)[..., None]
    T = np.asarray(T_global_ego, dtype=float) @ camera.T_ego_cam
    return pts_cam @ T[:3, :3].T + T[:3, 3]


def _inside(points: np.ndarray, T_global_frame: np.ndarray, lo: np.ndarray, hi: np.ndarray,
            tol_m: np.ndarray) -> np.ndarray:
    """(N,) whether global points (N, 3) lie in the box [lo, hi] (3,) of a frame, widened by tol_m (N,)."""
    T = np.linalg.inv(T_global_frame)
    p = points @ T[:3, :3].T + T[:3, 3]
    t = tol_m[:, None]
    return np.all((p >= lo - t) & (p <= hi + t), axis=1)


def cue_masks(frame, camera: Camera, T_global_ego: np.ndarray, agent: AgentVisual, asset: AgentAsset,
              hide_cues: bool = False) -> dict[str, np.ndarray]:
    """{lamp group or "head": (H, W) bool} pixels of `frame` showing that part of `agent`.

    `asset` must be the one the renderer drew (same cue_scale); lamp groups are those of its body
    (headlight, tail, brake, indicator_left, indicator_right), "head" only for pedestrians.
    """
    mine = frame.instance == agent.instance_id
    pts = surface_points(frame.depth, camera, T_global_ego)[mine]  # (N, 3)
    tol_m = TOL_M + TOL_PER_M2 * frame.depth[mine].astype(np.float64) ** 2  # (N,)
    T_box = agent_pose(agent)
    out = {}
    body = asset.body
    for start, stop, group in body.lamp_parts:
        p = body.positions[start:stop]
        hit = _inside(pts, T_box, p.min(axis=0), p.max(axis=0), tol_m)
        if group in out:
            out[group] |= hit
        else:
            out[group] = hit
    if asset.head is not None:
        T_head = head_pose(T_box, asset.head_pivot, agent, hide_cues)
        p = asset.head.positions
        out["head"] = _inside(pts, T_head, p.min(axis=0), p.max(axis=0), tol_m)
    masks = {}
    for name, hit in out.items():
        m = np.zeros_like(mine)
        m[mine] = hit
        masks[name] = m
    return masks
