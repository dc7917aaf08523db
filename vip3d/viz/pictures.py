"""Static pictures for READMEs and for users without the rerun viewer.

`camera_mosaic`: the six cameras of a keyframe in a 2x3 grid (nuScenes layout: FRONT_LEFT, FRONT,
FRONT_RIGHT over BACK_LEFT, BACK, BACK_RIGHT) with box wireframes projected into them, drawn with
PIL so every pixel is where the projection puts it. `birds_eye`: the ego's surroundings seen from
above (matplotlib, Agg backend), ego x pointing up: map, ground-truth boxes and futures, predicted
boxes and their K trajectories.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot anywhere: pictures are written on machines without a display
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon
from PIL import Image, ImageDraw

from vip3d.data.geometry import apply_xy, invert
from vip3d.errors import UserError
from vip3d.files import atomic_path
from vip3d.viz import colors
from vip3d.viz.blueprint import GRID_ORDER
from vip3d.viz.geometry import box_corners, box_footprint, project_box
from vip3d.viz.hdmap import MapView
from vip3d.viz.results import PredictedAgent
from vip3d.viz.scene import FrameView


def camera_mosaic(
    frame: FrameView, preds: list[PredictedAgent] | None = None, gt_boxes: bool = True, line_px: int = 2
) -> np.ndarray:
    """(2 H, 3 W, 3) uint8 mosaic of the keyframe's cameras; a missing camera is a black tile."""
    if not frame.cameras:
        raise UserError(f"sample {frame.sample_token}: no camera images to show")
    W, H = frame.cameras[0].width, frame.cameras[0].height
    mosaic = Image.new("RGB", (3 * W, 2 * H))
    for slot, name in enumerate(GRID_ORDER):
        cam = frame.camera(name)
        if cam is None:
            continue
        try:
            tile = Image.open(cam.image_path).convert("RGB")
        except OSError:
            raise UserError(f"{cam.image_path}: camera image missing or unreadable") from None
        if tile.size != (W, H):
            tile = tile.resize((W, H))
        draw = ImageDraw.Draw(tile)
        T_global_cam = frame.T_global_ego @ cam.T_ego_cam
        boxes = [(box_corners(a.translation, a.size_wlh, a.yaw), colors.class_color(a.class_name))
                 for a in (frame.agents if gt_boxes else ())]
        boxes += [(box_corners(p.translation, p.size_wlh, p.yaw), colors.track_color(p.track_id))
                  for p in (preds or ())]
        for corners, rgb in boxes:
            for (x0, y0), (x1, y1) in project_box(corners, T_global_cam, cam.K, W, H):
                draw.line([(x0, y0), (x1, y1)], fill=tuple(rgb), width=line_px)
        draw.text((4, 2), name.replace("CAM_", ""), fill=(255, 255, 255))
        mosaic.paste(tile, ((slot % 3) * W, (slot // 3) * H))
    return np.asarray(mosaic)


def _to_ego_xy(frame: FrameView, xy_global: np.ndarray) -> np.ndarray:
    """(N, 2) global xy -> (N, 2) ego xy of `frame` (ground plane)."""
    return apply_xy(invert(frame.T_global_ego), np.asarray(xy_global, dtype=np.float64))


def _rgbf(rgb) -> tuple[float, ...]:
    """0-255 colour -> matplotlib's 0-1."""
    return tuple(c / 255 for c in rgb)


class _TopView:
    """Matplotlib axes drawn in the ego frame of ``frame``: ego x up, ego y to the left."""

    def __init__(self, ax, frame: FrameView):
        self.ax, self.frame = ax, frame

    def ego(self, xy_global: np.ndarray) -> np.ndarray:
        """Global (N, 2) -> ego (N, 2)."""
        return _to_ego_xy(self.frame, xy_global)

    def plot(self, xy_ego: np.ndarray, **kw) -> None:
        """A line through ego points (axes are (y, x))."""
        self.ax.plot(xy_ego[:, 1], xy_ego[:, 0], **kw)

    def patch(self, xy_ego: np.ndarray, **kw) -> None:
        """A closed polygon of ego points."""
        self.ax.add_patch(Polygon(np.column_stack([xy_ego[:, 1], xy_ego[:, 0]]), closed=True, **kw))


def birds_eye(
    frame: FrameView,
    scene_map: MapView | None,
    preds: list[PredictedAgent] | None = None,
    extent_m: float = 40.0,
    size_px: int = 800,
    title: str = "",
) -> np.ndarray:
    """(size_px, size_px, 3) uint8 top view of +-extent_m around the ego, ego x up, ego y left.

    Pixel (row, col) of ego point (x, y): row = (extent - x) / (2 extent) * size, col = (extent - y) /
    (2 extent) * size. Ground truth: boxes filled in class colour (alpha 0.35) with a heading tick
    (vehicles) or a dot (pedestrians), cue labels ("L", "BRK") beside them, futures green dashed.
    Predictions: box outlines and trajectories in the track's colour, alpha and width by mode score.
    """
    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(extent_m, -extent_m)  # horizontal axis is ego y, growing to the left
    ax.set_ylim(-extent_m, extent_m)
    ax.set_aspect("equal")
    ax.axis("off")
    view = _TopView(ax, frame)
    if scene_map is not None:
        _draw_map(view, scene_map)
    for a in frame.agents:
        _draw_agent(view, a)
    for p in preds or ():
        _draw_prediction(view, p)
    view.patch(box_footprint((1.3, 0.0), (1.8, 4.2), 0.0), facecolor=_rgbf(colors.EGO_COLOR), lw=0, zorder=6)
    _draw_legend(ax, bool(preds), title)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _draw_map(view: _TopView, scene_map: MapView) -> None:
    """Drivable area, walkways and crosswalks filled; lanes solid, lane connectors dotted."""
    for poly in scene_map.drivable:
        view.patch(view.ego(poly), facecolor="0.92", lw=0, zorder=0)
    for poly in scene_map.walkways:
        view.patch(view.ego(poly), facecolor=_rgbf(colors.WALKWAY_COLOR), alpha=0.25, lw=0, zorder=0)
    for poly in scene_map.crosswalks:
        view.patch(view.ego(poly), facecolor=_rgbf(colors.CROSSWALK_COLOR), alpha=0.3, lw=0)
    for line in scene_map.lanes:
        view.plot(view.ego(line), color=_rgbf(colors.LANE_COLOR), lw=1, zorder=1)
    for line in scene_map.lane_connectors:
        view.plot(view.ego(line), color=_rgbf(colors.CONNECTOR_COLOR), lw=0.8, ls=":", zorder=1)


def _draw_agent(view: _TopView, a) -> None:
    """A GT agent: its box filled, a heading tick or a dot, its cue label and its future."""
    rgb = _rgbf(colors.class_color(a.class_name))
    view.patch(view.ego(box_footprint(a.translation[:2], a.size_wlh[:2], a.yaw)), facecolor=rgb, alpha=0.35, lw=0,
               zorder=2)
    centre = view.ego(a.translation[None, :2])
    if a.class_name == "pedestrian":  # a 0.6 m box is a few pixels: mark it
        view.ax.scatter(centre[:, 1], centre[:, 0], s=12, color=rgb, zorder=3)
    elif a.class_name == "vehicle":  # heading: a tick from the centre to the front
        front = a.translation[:2] + 0.5 * a.size_wlh[1] * np.array([np.cos(a.yaw), np.sin(a.yaw)])
        view.plot(np.concatenate([centre, view.ego(front[None])]), color=rgb, lw=1, zorder=3)
    cue = a.cue.label() if a.cue else ""
    if cue:  # to the left of the box in the picture (ego +y)
        at = centre[0] + [0.0, 0.5 * a.size_wlh[0] + 0.6]
        view.ax.text(at[1], at[0], cue, fontsize=6, ha="right", va="center", color="0.15", zorder=7)
    if a.class_name != "other" and a.future_valid.any():
        fut = view.ego(np.concatenate([a.translation[None, :2], a.future_xy[a.future_valid]]))
        view.plot(fut, color=_rgbf(colors.GT_FUTURE_COLOR), lw=1.5, ls="--", zorder=3)


def _draw_prediction(view: _TopView, p: PredictedAgent) -> None:
    """A predicted agent: its box outlined and its modes, in its track's colour, width and alpha by score."""
    rgb = _rgbf(colors.track_color(p.track_id))
    view.patch(view.ego(box_footprint(p.translation[:2], p.size_wlh[:2], p.yaw)), fill=False, edgecolor=rgb, lw=1.5,
               zorder=4)
    best = float(p.traj_scores.max()) if len(p.traj_scores) else 1.0
    for traj, s in zip(p.trajectories, p.traj_scores):
        rel = float(s) / (best or 1.0)
        xy = view.ego(np.concatenate([p.translation[None, :2], traj]))
        view.plot(xy, color=rgb, lw=0.5 + 1.5 * rel, alpha=0.25 + 0.75 * rel, zorder=5)


def _draw_legend(ax, with_predictions: bool, title: str) -> None:
    """The legend (upper right) and the title (upper left)."""
    handles = [Line2D([], [], color=_rgbf(colors.CLASS_COLORS["vehicle"]), lw=4, alpha=0.5, label="GT vehicle"),
               Line2D([], [], color=_rgbf(colors.CLASS_COLORS["pedestrian"]), lw=4, alpha=0.5, label="GT pedestrian"),
               Line2D([], [], color=_rgbf(colors.GT_FUTURE_COLOR), ls="--", label="GT future")]
    if with_predictions:
        handles.append(Line2D([], [], color="0.3", lw=1.5, label="predicted (colour = track)"))
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.8)
    if title:
        ax.text(0.01, 0.99, title, transform=ax.transAxes, va="top", fontsize=8)


def save_png(image: np.ndarray, path: Path) -> Path:
    """Write an (H, W, 3) uint8 image as PNG, atomically (a crash leaves no half-written file)."""
    path = Path(path)
    with atomic_path(path) as partial:
        Image.fromarray(image).save(partial, format="PNG")
    return path
