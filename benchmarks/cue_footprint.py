"""Cue footprint: how many CAM_FRONT pixels a lit indicator and a pedestrian's head cover, by distance
and cue scale, at the rendered resolution and in the band of rows the model sees.

    .venv/bin/python benchmarks/cue_footprint.py [--cue-scales 1 2 3] [--distances 5 10 ...] [--json OUT]

One agent at a time on flat ground, straight ahead of CAM_FRONT (nothing occludes it): a car seen
from behind with its left indicator lit, and a pedestrian standing side on (nose and cap brim in
profile). Distance is along the camera's axis from the camera to the car's rear face (where its
rear indicators are) or to the pedestrian's box centre. A cue of a few pixels covers more or fewer
pixel centres as it moves by a fraction of a pixel, so each figure is the mean over a --jitter x
--jitter grid of sub-pixel shifts of the agent (sideways and up, less than one pixel each at that
distance): the expected count, where one placement reads anything from its floor to its ceiling.
The cue's pixels come from the renderer's
instance and depth images (renderers.cue_pixels): the lit indicator's, and the head's with its
nose, cap and brim. "model" counts them as the model's input sees them: only pixels whose centre
lies in the band of rows --crop-rows, each weighted by the band's resize to --model-hw (the area a
pixel covers there; cpu-small: rows 0.3-0.8 of 400x225 -> 400x112, i.e. x 1.0 and y 112/112.5).
Prints a table per cue (mean pixels at the rendered size / in the model's band) and optionally a JSON.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from renderers.assets import build_agent_asset  # noqa: E402
from renderers.cue_pixels import cue_masks  # noqa: E402
from renderers.rig import CameraRig, nuscenes_rig  # noqa: E402
from renderers.sample_world import make_agent  # noqa: E402
from renderers.types import AgentKind, LampState, StaticWorld  # noqa: E402

CAMERA = "CAM_FRONT"
CUES = {"indicator": "lit rear indicator of a car seen from behind",
        "head": "pedestrian's head (face, nose, cap, brim), side on"}


def cue_agent(cue: str, distance_m: float, cam_xy: np.ndarray, lateral_m: float, up_m: float = 0.0):
    """The agent showing `cue` at `distance_m` ahead of the camera at ego (x, y) `cam_xy` [m], raised by `up_m`."""
    if cue == "indicator":
        lamps = LampState(left_indicator_lit=True)
        length = make_agent(1, AgentKind.CAR, 0.0, 0.0, 0.0).size_wlh[1]
        agent = make_agent(1, AgentKind.CAR, cam_xy[0] + distance_m + length / 2,  # its rear face at the distance
                           cam_xy[1] + lateral_m, 0.0, lamps=lamps)
    else:
        agent = make_agent(1, AgentKind.PEDESTRIAN, cam_xy[0] + distance_m, cam_xy[1] + lateral_m, math.pi / 2)
    return replace(agent, translation=agent.translation + np.array([0.0, 0.0, up_m]))


def model_pixels(mask: np.ndarray, crop_rows: tuple[float, float], model_hw: tuple[int, int]) -> float:
    """Pixels of a (H, W) mask in the model's input: rows inside the crop band, times the resize's area scale."""
    h, w = mask.shape
    top, bottom = crop_rows[0] * h, crop_rows[1] * h
    centres = np.arange(h) + 0.5
    band = (centres >= top) & (centres < bottom)
    scale = (model_hw[1] / w) * (model_hw[0] / (bottom - top))
    return float(mask[band].sum() * scale)


def measure(cue_scales, distances_m, rig_scale: float, crop_rows, model_hw, lateral_m: float,
            jitter: int) -> list[dict]:
    """One record per (cue, cue scale, distance): mean pixels at the rendered size and in the model's band."""
    from renderers.renderer import SixCameraRenderer

    cam = nuscenes_rig(rig_scale)[CAMERA]
    rig = CameraRig(cameras=(cam,))
    world = StaticWorld(ground_extent=(-150.0, -150.0, 150.0, 150.0))
    ego = np.eye(4)
    cam_xy = cam.T_ego_cam[:2, 3]
    rows = []
    for s in cue_scales:
        renderer = SixCameraRenderer(rig, cue_scale=s)
        try:
            for cue in CUES:
                for d in distances_m:
                    px, model, agent_px = [], [], []
                    for i in range(jitter):
                        for j in range(jitter):
                            # Sub-pixel shifts: one pixel at depth d is d / f metres.
                            agent = cue_agent(cue, d, cam_xy, lateral_m + (i + 0.5) / jitter * d / cam.K[0, 0],
                                              (j + 0.5) / jitter * d / cam.K[1, 1])
                            renderer.set_scene(world, [agent])
                            frame = renderer.render(ego, [agent])[0]
                            asset = build_agent_asset(agent.kind, agent.size_wlh, agent.color, s)
                            part = "indicator_left" if cue == "indicator" else "head"
                            mask = cue_masks(frame, cam, ego, agent, asset)[part]
                            px.append(int(mask.sum()))
                            model.append(model_pixels(mask, crop_rows, model_hw))
                            agent_px.append(int((frame.instance == agent.instance_id).sum()))
                    rows.append({"cue": cue, "cue_scale": s, "distance_m": d, "pixels": float(np.mean(px)),
                                 "pixels_min": min(px), "pixels_max": max(px), "model_pixels": float(np.mean(model)),
                                 "agent_pixels": float(np.mean(agent_px)), "samples": len(px)})
        finally:
            renderer.close()
    return rows


def format_tables(rows: list[dict], cue_scales, distances_m, size_wh, crop_rows, model_hw) -> str:
    """One text table per cue: a row per distance, a column per cue scale ("rendered / model")."""
    lines = [f"{CAMERA} at {size_wh[0]}x{size_wh[1]}; model band: rows {crop_rows[0]:.2f}-{crop_rows[1]:.2f} "
             f"resized to {model_hw[1]}x{model_hw[0]}; pixels rendered / in the model's band"]
    by = {(r["cue"], r["cue_scale"], r["distance_m"]): r for r in rows}
    for cue, title in CUES.items():
        lines += ["", title, f"{'dist_m':>7}" + "".join(f"{f'cue x{s:g}':>18}" for s in cue_scales)]
        for d in distances_m:
            cells = [f"{by[cue, s, d]['pixels']:.1f} / {by[cue, s, d]['model_pixels']:.1f}" for s in cue_scales]
            lines.append(f"{d:>7g}" + "".join(f"{c:>18}" for c in cells))
    return "\n".join(lines)


def main() -> int:
    """Entry point."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cue-scales", type=float, nargs="+", default=[1.0, 2.0, 3.0], help="cue scales (1 = realistic)")
    p.add_argument("--distances", type=float, nargs="+", default=[5, 10, 15, 20, 25, 30, 40, 50],
                   help="distances ahead of the camera [m]")
    p.add_argument("--lateral-m", type=float, default=0.0, help="the agent's offset to the left of the camera [m]")
    p.add_argument("--rig-scale", type=float, default=0.25, help="camera size as a share of 1600x900 (0.25: 400x225)")
    p.add_argument("--crop-rows", type=float, nargs=2, default=[0.3, 0.8], help="the model's band of rows (fractions)")
    p.add_argument("--model-hw", type=int, nargs=2, default=[112, 400], help="the model's input height and width")
    p.add_argument("--jitter", type=int, default=4, help="sub-pixel shifts per axis to average over (1: none)")
    p.add_argument("--json", type=Path, default=None, help="also write the records here")
    args = p.parse_args()
    if any(s <= 0 for s in args.cue_scales) or any(d <= 0 for d in args.distances) or args.jitter < 1:
        p.error("cue scales and distances must be > 0 and --jitter >= 1")
    if not 0.0 <= args.crop_rows[0] < args.crop_rows[1] <= 1.0:
        p.error(f"--crop-rows must be 0 <= top < bottom <= 1, got {args.crop_rows}")
    crop, hw = tuple(args.crop_rows), tuple(args.model_hw)
    rows = measure(args.cue_scales, args.distances, args.rig_scale, crop, hw, args.lateral_m, args.jitter)
    cam = nuscenes_rig(args.rig_scale)[CAMERA]
    print(format_tables(rows, args.cue_scales, args.distances, (cam.width, cam.height), crop, hw))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"camera": CAMERA, "image_wh": [cam.width, cam.height], "crop_rows": crop,
                                         "model_hw": hw, "lateral_m": args.lateral_m, "jitter": args.jitter,
                                         "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
