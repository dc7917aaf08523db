"""Per-agent visibility across the six cameras, nuScenes visibility bins, and 2D boxes from masks.

visibility fraction = (instance pixels of the agent in all cameras) / (pixels it would cover in
all cameras if nothing occluded it). The numerator comes from the rendered instance images. The
denominator is computed per agent without rendering: every agent mesh is built from convex parts
(boxes, hulls, cylinders, spheres; assets.TriangleSoup.parts), so its unoccluded silhouette in a
camera is the union of the projected convex hulls of its parts (each part clipped to the near plane
in 3D first, exact for a convex part), intersected with the image rectangle. Its *area* is used
as the pixel count: GL fills a pixel when its centre is covered, so the expected pixel count of a
polygon equals its area. Vectorised with shapely; a few ms per agent.

Error of the choice (measured on single unoccluded agents, tests/renderers/test_visibility.py):
cars, trucks, buses and bicycles read 0.99-1.0 out to 60 m; thin objects (pedestrians, cones,
barriers) at 40-60 m cover 5-20 pixels, where pixel-centre sampling noise is 10-25 % (a fully
visible pedestrian at 60 m can read ~0.8). Lamps (protruding 3-5 cm, more at a cue_scale above 1)
are left out of the silhouette; fractions are clipped to 1. Heads are in it at the renderer's
cue_scale, so the counter must be given the same one. Camera overlaps count in both numerator and
denominator, as in nuScenes ("fraction of the annotation visible in all six images").
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from renderers.assets import AgentAsset, agent_pose, build_agent_asset, head_pose
from renderers.rig import CameraRig
from renderers.types import AgentVisual

VISIBILITY_BINS = (("1", 0.0, 0.4), ("2", 0.4, 0.6), ("3", 0.6, 0.8), ("4", 0.8, 1.0))  # token, lo, hi


def visibility_token(fraction: float) -> str:
    """nuScenes visibility token: "1" (0-40 %), "2" (40-60 %), "3" (60-80 %), "4" (80-100 %)."""
    if not 0.0 <= fraction <= 1.0 + 1e-9:
        raise ValueError(f"visibility fraction must be in [0, 1], got {fraction}")
    for token, _, hi in VISIBILITY_BINS[:-1]:
        if fraction < hi:
            return token
    return "4"


def boxes_2d(frames) -> list[dict[int, tuple[int, int, int, int]]]:
    """Per camera {instance_id: (x0, y0, x1, y1)} in pixels, x1/y1 exclusive, from the instance masks."""
    out = []
    for f in frames:
        ids = f.instance
        ys, xs = np.nonzero(ids)
        boxes = {}
        if len(xs):
            vals = ids[ys, xs]
            order = np.argsort(vals, kind="stable")
            vals, xs, ys = vals[order], xs[order], ys[order]
            uniq, start = np.unique(vals, return_index=True)
            x0, x1 = np.minimum.reduceat(xs, start), np.maximum.reduceat(xs, start)
            y0, y1 = np.minimum.reduceat(ys, start), np.maximum.reduceat(ys, start)
            for k, i in enumerate(uniq):
                boxes[int(i)] = (int(x0[k]), int(y0[k]), int(x1[k]) + 1, int(y1[k]) + 1)
        out.append(boxes)
    return out


def _clip_near(points_cam: np.ndarray, znear: float) -> np.ndarray:
    """Points whose convex hull is (hull of points_cam) intersected with z >= znear."""
    front = points_cam[:, 2] >= znear
    if front.all() or not front.any():
        return points_cam[front]
    a, b = points_cam[front], points_cam[~front]
    # Every segment between a front and a back point lies in the convex part, so its crossing with
    # the plane does too; the crossings of the hull's own edges are among them.
    t = (znear - a[:, None, 2]) / (b[None, :, 2] - a[:, None, 2])
    cross = a[:, None, :] + t[..., None] * (b[None, :, :] - a[:, None, :])
    return np.concatenate([a, cross.reshape(-1, 3)])


def _unique_part_points(positions: np.ndarray, parts: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Distinct vertices of each convex part: points (M, 3) and their part index (M,)."""
    pts, idx = [], []
    for k, (s, e) in enumerate(parts):
        u = np.unique(np.round(positions[s:e].astype(np.float64), 5), axis=0)
        pts.append(u)
        idx.append(np.full(len(u), k))
    return np.concatenate(pts), np.concatenate(idx)


class SilhouetteCounter:
    """Unoccluded silhouette areas of agents [px], with part geometry cached by (kind, size).

    `cue_scale` must be the renderer's (assets.build_agent_asset): it sizes pedestrians' heads.
    """

    def __init__(self, rig: CameraRig, znear_m: float = 0.1, cue_scale: float = 1.0):
        self.rig, self.znear_m, self.cue_scale = rig, znear_m, float(cue_scale)
        self._cache: dict[tuple, tuple] = {}
        self._T_cam_ego = [np.linalg.inv(c.T_ego_cam) for c in rig]
        self._image = [shapely.box(0, 0, c.width, c.height) for c in rig]

    def _geometry(self, a: AgentVisual):
        key = (a.kind, tuple(np.round(np.asarray(a.size_wlh, dtype=float), 4)))
        if key not in self._cache:
            asset: AgentAsset = build_agent_asset(a.kind, a.size_wlh, a.color, self.cue_scale)
            body = _unique_part_points(asset.body.positions, asset.body.parts)
            head = None if asset.head is None else _unique_part_points(asset.head.positions, asset.head.parts)
            self._cache[key] = (asset, body, head)
        return self._cache[key]

    def _points_global(self, a: AgentVisual, hide_cues: bool) -> tuple[np.ndarray, np.ndarray]:
        asset, (pb, ib), head = self._geometry(a)
        T = agent_pose(a)
        pts, idx = [pb @ T[:3, :3].T + T[:3, 3]], [ib]
        if head is not None:
            Th = head_pose(T, asset.head_pivot, a, hide_cues)
            pts.append(head[0] @ Th[:3, :3].T + Th[:3, 3])
            idx.append(head[1] + ib.max() + 1)
        return np.concatenate(pts), np.concatenate(idx)

    def areas(self, T_global_ego: np.ndarray, agent: AgentVisual, hide_cues: bool = False) -> np.ndarray:
        """(n_cameras,) image area [px] the agent would cover in each camera if nothing occluded it."""
        pts_g, part = self._points_global(agent, hide_cues)
        T_ego_global = np.linalg.inv(np.asarray(T_global_ego, dtype=float))
        pts_e = pts_g @ T_ego_global[:3, :3].T + T_ego_global[:3, 3]
        out = np.zeros(len(self.rig))
        for i, cam in enumerate(self.rig):
            T = self._T_cam_ego[i]
            pc = pts_e @ T[:3, :3].T + T[:3, 3]
            if pc[:, 2].max() < self.znear_m:
                continue
            if pc[:, 2].min() < self.znear_m:  # some part crosses the near plane: clip those parts
                pieces, pidx = [], []
                for k in np.unique(part):
                    c = _clip_near(pc[part == k], self.znear_m)
                    pieces.append(c)
                    pidx.append(np.full(len(c), k))
                pc, pi = np.concatenate(pieces), np.concatenate(pidx)
            else:
                pi = part
            uv = (pc @ cam.K.T)[:, :2] / pc[:, 2:3]
            if uv[:, 0].max() < 0 or uv[:, 1].max() < 0 or uv[:, 0].min() > cam.width or uv[:, 1].min() > cam.height:
                continue
            pi = np.unique(pi, return_inverse=True)[1]  # parts wholly behind the near plane are gone
            hulls = shapely.convex_hull(shapely.multipoints(uv, indices=pi))
            # Polygon area = expected pixel count under GL's pixel-centre sampling rule.
            out[i] = shapely.union_all(hulls).intersection(self._image[i]).area
        return out


def visibility_fractions(frames, rig: CameraRig, T_global_ego: np.ndarray, agents: Sequence[AgentVisual],
                         hide_cues: bool = False, counter: SilhouetteCounter | None = None) -> dict[int, float]:
    """{instance_id: visible fraction in [0, 1]} over the six cameras (0 if in no camera's view)."""
    counter = counter or SilhouetteCounter(rig)
    visible = {}
    for f in frames:
        ids, n = np.unique(f.instance[f.instance > 0], return_counts=True)
        for i, c in zip(ids.tolist(), n.tolist()):
            visible[i] = visible.get(i, 0) + c
    out = {}
    for a in agents:
        total = float(counter.areas(T_global_ego, a, hide_cues).sum())
        seen = visible.get(a.instance_id, 0)
        out[a.instance_id] = 0.0 if total < 0.5 else min(1.0, seen / total)
    return out
