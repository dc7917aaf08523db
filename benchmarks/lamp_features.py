"""Where is the lamp lost? Linear probes of the cue at the lamp itself: pixels, then the frozen FPN.

`vip3d probe` reads the cue from a detector's or ViP3D's agent queries (results/perception/,
results/pretrained-frozen-agentmap-4800/). This asks the two questions before the queries, with the
ground-truth boxes, so no detection, tracking or motion enters:

    pixels    the model's own input images (normalised, 400x112 on cpu-small) in a PATCH x PATCH
              patch around the projection of each lamp point of the GT box: is the cue in the
              pixels at this resolution at all?
    fpn0      the finest FPN level (stride 4) bilinear at the same points (the DETR3D head's own
              sampler, ``sample_multiview``): does the frozen backbone keep it?
    fpn_all   every FPN level at the same points.
    centre    every FPN level at the box centre alone (what a one-point DETR3D query samples).

With ``--detections`` the checkpoint's detector runs too (as `vip3d probe --source detections`), only
GT agents it matches (same class, <= 2 m) are kept, and two more sets are probed on the same samples:

    fpn_pred  every FPN level at the lamp points of the *detected* box (its centre, size and yaw:
              where the head's keypoints land, give or take its refinement)
    fpn_pred_unflipped  the same with the detected yaw turned by pi where it is more than 90 degrees
              from the GT heading (an oracle for the box's front / back only)
    queries   the detection's agent query (what `vip3d probe --source detections` reads)
    fpn0_pred  the finest FPN level alone at the detected box's lamp points
    fpn0_pred_win{R}  the same level max-pooled over (2R+1) x (2R+1) cells first (R = 2, 3: +-8,
              +-12 px at stride 4): does a search window around each keypoint find the lamp the
              box's error misses? (``fpn0_win2`` the same at the GT box's lamps: what the pooling costs;
              ``fpn0_pred_win3_unflipped`` with the oracle front / back)

and the detected lamp points' pixel error against the GT box's (per matched agent: the median over its
points of the distance between the two projections, averaged over the cameras that see both). How far
off may a keypoint be? Without detections, too:

    fpn0_shift{D}  the finest level at the lamp points of the GT box moved by D m (0.25, 0.5, 1) in a
              random horizontal direction (one per agent and frame, seeded): the probe's fall with the
              box's position error alone, its yaw and size kept

``--sets`` probes only the feature sets it names (each probe of 3000 features takes minutes).

Lamp points: where SimScenes' car model puts them (``car_lamp_units``, after renderers/assets.py's
``car_soup``): the four indicators (front and rear corners) and the two brake lights, at lamp
height; pedestrians: the head (the box's top keypoint, ``BOX_KEYPOINTS``). Each point is averaged
over the cameras that see it; a point no camera sees is zeros. Samples: every GT car (trucks and buses,
13% of the vehicles, have their lamps elsewhere: left out) and pedestrian within 50 m of the ego with
a cue record, every keyframe of the fit and eval splits; probes and
bands as `vip3d probe`'s (``vip3d.probe.probe_task``: class-balanced logistic regression fitted on
the fit split, balanced accuracy on the eval split). Run it on a `--hide-cues` dataset for the
control: lamps dark, the pixel probe should fall to chance.

    .venv/bin/python benchmarks/lamp_features.py --checkpoint weights/perception-cpu-small-cues.pt \\
        --data /work/data/small [--detections] [--feature-cache /work/cache] [--max-scenes N] [--bands 0-30,all]
        [--threads 1] [--out F.json]

``--feature-cache``: read the FPN levels from a `vip3d train --feature-cache` folder of the same
weights (computed and written there where missing), as the frozen grid's trainings do.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from vip3d.checkpoint import load_checkpoint
from vip3d.data.dataset import scene_frames
from vip3d.data.ground_truth import GroundTruth
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import split_scene_names
from vip3d.feature_cache import FeatureCache, FrozenFeatures
from vip3d.files import write_text_atomic
from vip3d.model.detr3d_head import BOX_KEYPOINTS, MIN_DEPTH_M, project_points, sample_multiview
from vip3d.metrics.epa import match_agents
from vip3d.predict import DETECTION_MIN_SCORE, DetectionPipeline
from vip3d.probe import BANDS, MATCH_THRESHOLD_M, MAX_RANGE_M, TASKS, agent_labels, probe_task, watch_traffic_rad

PATCH = 5  # [px] side of the pixel patch around each lamp point (a lit lamp: 3-12 px at 15-30 m)
HEAD = BOX_KEYPOINTS[5:6]  # the top: a pedestrian's head


def car_lamp_units(w: float, h: float) -> tuple[tuple[float, float, float], ...]:
    """The centres of a SimScenes car's four indicators (front left / right, rear left / right) and
    two brake lights (rear left / right), in box units (x along the length, y the width, z the height,
    from the centre): renderers/assets.py's ``car_soup`` puts the lamps 0.06-0.22 m below the body's
    top (0.55 h above its bottom), the indicators in the outer 0.16 m of each corner, the brake lights
    0.17-0.45 m in from the sides in the cluster's lower half (the tail lights above them)."""
    top = 0.05 * h  # the body's top above the box centre [m]
    z, zb = (top - 0.14) / h, (top - 0.18) / h
    ind, brake = 0.5 - 0.08 / w, 0.5 - 0.31 / w
    return ((0.5, ind, z), (0.5, -ind, z), (-0.5, ind, z), (-0.5, -ind, z), (-0.5, brake, zb), (-0.5, -brake, zb))


PROBED = ("indicator", "brake", "head")
PROBED_CATEGORIES = ("vehicle.car", "human.pedestrian.adult")


def ego_boxes(agents: list, T_global_ego: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (A, 3) [m], sizes (A, 3) w, l, h [m] and yaws (A,) [rad] of GT ``agents`` in the ego frame."""
    inv = np.linalg.inv(T_global_ego)
    centre = np.array([a.translation for a in agents], dtype=np.float64).reshape(-1, 3) @ inv[:3, :3].T + inv[:3, 3]
    ego_yaw = np.arctan2(T_global_ego[1, 0], T_global_ego[0, 0])
    yaw = np.array([a.yaw for a in agents], dtype=np.float64) - ego_yaw
    size = np.array([a.size_wlh for a in agents], dtype=np.float64).reshape(-1, 3)
    return centre, size, yaw


def box_points(centre: np.ndarray, size: np.ndarray, yaw: np.ndarray, units) -> np.ndarray:
    """(A, K, 3) ego points [m] of keypoints ``units`` (K, 3) [box units: x along the length, y the
    width, z the height, from the centre] of each box."""
    u = np.asarray(units, dtype=np.float64)[None]  # (1, K, 3)
    lx, ly, lz = u[..., 0] * size[:, 1:2], u[..., 1] * size[:, 0:1], u[..., 2] * size[:, 2:3]
    cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return centre[:, None] + np.stack([cos * lx - sin * ly, sin * lx + cos * ly, lz], axis=-1)


def pixel_patches(images: torch.Tensor, points: torch.Tensor, ego_to_image: torch.Tensor, patch: int = PATCH) -> torch.Tensor:
    """(P, 3 * patch * patch) pixels of ``images`` (N, 3, H, W) around each ego point (P, 3), averaged
    over the cameras whose image holds the point; zeros where none does."""
    n, c, h, w = images.shape
    uv, depth = project_points(points[None].float(), ego_to_image[None].float())  # (1, N, P, 2), (1, N, P)
    uv, depth = uv[0], depth[0]
    col, row = uv[..., 0].floor().long(), uv[..., 1].floor().long()  # the pixel holding the point
    seen = (depth > MIN_DEPTH_M) & (col >= 0) & (col < w) & (row >= 0) & (row < h)  # (N, P)
    half = patch // 2
    padded = torch.nn.functional.pad(images, (half, half, half, half))
    out = images.new_zeros(points.shape[0], c * patch * patch)
    views = seen.sum(dim=0)
    for cam, p in zip(*torch.nonzero(seen, as_tuple=True)):
        r, q = int(row[cam, p]), int(col[cam, p])
        out[p] += padded[cam, :, r:r + patch, q:q + patch].reshape(-1)
    return out / views.clamp_min(1)[:, None]


def level_features(levels: list[torch.Tensor], points: torch.Tensor, ego_to_image: torch.Tensor,
                   image_hw: tuple[int, int]) -> list[torch.Tensor]:
    """Per FPN level, (P, C) features bilinear at ego points (P, 3) (the DETR3D head's sampler,
    averaged over the cameras that see a point)."""
    out = []
    for level in range(len(levels)):
        weights = points.new_zeros(1, points.shape[0], len(levels), dtype=torch.float32)
        weights[..., level] = 1.0
        one = [f if i == level else f[:, :, :, :1, :1] for i, f in enumerate(levels)]  # zero weight: no copy
        out.append(sample_multiview(one, points[None].float(), ego_to_image[None].float(), image_hw, weights)[0])
    return out


#: half-sides [cells of the stride-4 level] of the max-pooled search windows of the ``*_win{R}`` sets
WINDOWS = (2, 3)


def pooled_level(level: torch.Tensor, radius: int) -> torch.Tensor:
    """(1, N, C, h, w) -> the same, each cell the channel-wise max over the (2 radius + 1)^2 cells
    around it (the map's border pads as -inf: a window past the edge takes its cells inside)."""
    b, n, c, h, w = level.shape
    pooled = torch.nn.functional.max_pool2d(level.reshape(b * n, c, h, w), 2 * radius + 1, stride=1, padding=radius)
    return pooled.reshape(b, n, c, h, w)


#: [m] how far the ``fpn0_shift{D}`` sets move each GT box (the detected boxes' position error within
#: 30 m: ~0.65 m)
SHIFTS_M = (0.25, 0.5, 1.0)


def shifted_points(pts: list[torch.Tensor], distance_m: float, rng: np.random.Generator) -> torch.Tensor:
    """The points of each box in ``pts`` (per box (K, 3) ego [m]) moved together by ``distance_m`` in a
    horizontal direction drawn from ``rng`` per box, concatenated."""
    angle = rng.uniform(0.0, 2 * np.pi, size=len(pts))
    moves = [torch.tensor([np.cos(a) * distance_m, np.sin(a) * distance_m, 0.0], dtype=p.dtype) for a, p in zip(angle, pts)]
    return torch.cat([p + m for p, m in zip(pts, moves)])


def pixel_error(points: torch.Tensor, reference: torch.Tensor, ego_to_image: torch.Tensor,
                image_hw: tuple[int, int]) -> torch.Tensor:
    """(P,) [px] distance between the projections of ``points`` (P, 3) and ``reference`` (P, 3) ego [m],
    averaged over the cameras whose image holds both; NaN where none does."""
    h, w = image_hw
    uv, depth = project_points(torch.stack([points, reference]).float(), ego_to_image[None].expand(2, -1, -1, -1).float())
    inside = (depth > MIN_DEPTH_M) & (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
    both = inside[0] & inside[1]  # (N, P)
    gap = (uv[0] - uv[1]).norm(dim=-1) * both
    return gap.sum(dim=0) / both.sum(dim=0)  # 0 / 0: NaN where no camera sees both


def matched_detections(detector: DetectionPipeline, frame, agents: list, centre: np.ndarray):
    """Per agent (ego ``centre`` (A, 3)), the detection of its class matched to it (Hungarian, <=
    MATCH_THRESHOLD_M: `vip3d probe`'s rule) as (box (9,) ego [x, y, z, w, l, h, yaw, vx, vy], query (C,)),
    or None."""
    pred = detector.detect(frame, trajectories=False)
    boxes, labels = pred.boxes.double().numpy(), pred.labels.numpy()
    queries = pred.query_features.float().numpy()
    out: list = [None] * len(agents)
    for label in (0, 1):
        gi = [k for k, a in enumerate(agents) if a.label == label]
        pi = np.flatnonzero(labels == label)
        match = match_agents(boxes[pi, :2], centre[gi, :2], MATCH_THRESHOLD_M)
        for g, m in zip(gi, match):
            if m >= 0:
                out[g] = (boxes[pi[m]], queries[pi[m]])
    return out


def detected_points(found: list, keep: list, pts: list[torch.Tensor], yaw_error: list, unflip: bool) -> torch.Tensor:
    """The lamp (or head) points of each kept agent's matched detection (``matched_detections``), in the
    order of ``pts`` (the GT box's points, whose counts they keep; zeros where nothing matched); with
    ``unflip``, a detected yaw more than 90 degrees from the GT heading is turned by pi first."""
    out = []
    for k, f in enumerate(found):
        if f is None:
            out.append(torch.zeros(len(pts[k]), 3, dtype=torch.float64))
            continue
        box = f[0]
        yaw = box[6] + (np.pi if unflip and abs(yaw_error[k]) > np.pi / 2 else 0.0)
        units = car_lamp_units(float(box[3]), float(box[5])) if keep[k][0].label == 0 else HEAD
        out.append(torch.as_tensor(box_points(box[None, :3], box[None, 3:6], np.array([yaw]), units)[0]))
    return torch.cat(out)


def collect(model, cfg, reader, gt, scenes: list[str], source, watch_rad: float, progress: bool,
            detector: DetectionPipeline | None = None) -> list[dict]:
    """One sample per GT agent with a cue label within MAX_RANGE_M, every keyframe of ``scenes`` (with
    a ``detector``: only the agents it matches, with its box's lamp features and its query)."""
    samples = []
    frames = 0
    rng = np.random.default_rng(0)  # the fpn0_shift sets' directions
    with torch.no_grad():
        for frame in scene_frames(reader, "all", cfg.data, scenes=scenes):
            info = reader.sample(frame.sample_token[0])
            T = frame.T_global_ego[0].double().numpy()
            agents = [a for a in gt.agents(info.token) if a.cue is not None and a.category in PROBED_CATEGORIES]
            keep = []
            for a in agents:
                labels = agent_labels(a.label, a.category, a.cue, None, a.yaw, info.location, watch_rad)
                labels = {k: v for k, v in labels.items() if k in PROBED}
                dist = float(np.linalg.norm(np.asarray(a.translation[:2]) - T[:2, 3]))
                if labels and dist < MAX_RANGE_M:
                    keep.append((a, labels, dist))
            frames += 1
            if not keep:
                continue
            levels = source(frame.images)  # per level (1, N, C, h, w) float32
            centre, size, yaw = ego_boxes([a for a, _, _ in keep], T)
            units = [car_lamp_units(float(a.size_wlh[0]), float(a.size_wlh[2])) if a.label == 0 else HEAD
                     for a, _, _ in keep]
            pts = [torch.as_tensor(box_points(centre[k:k + 1], size[k:k + 1], yaw[k:k + 1], units[k])[0])
                   for k in range(len(keep))]
            every = torch.cat([*pts, torch.as_tensor(centre)])  # each agent's points, then the centres
            e2i, hw = frame.ego_to_image[0], tuple(frame.images.shape[-2:])
            at = level_features(levels, every, e2i, hw)  # per level (P, C)
            pixels = pixel_patches(frame.images[0], every, e2i)
            found = pred_at = unflipped_at = None
            pooled = {r: [pooled_level(levels[0], r)] for r in WINDOWS}
            win_at = level_features(pooled[2], every, e2i, hw)[0]
            shift_at = {d: level_features(levels[:1], shifted_points(pts, d, rng), e2i, hw)[0] for d in SHIFTS_M}
            if detector is not None:
                found = matched_detections(detector, frame, [a for a, _, _ in keep], centre)
                yaw_error = [None if f is None else float((f[0][6] - yaw[k] + np.pi) % (2 * np.pi) - np.pi)
                             for k, f in enumerate(found)]
                unflipped_points = detected_points(found, keep, pts, yaw_error, True)
                unflipped_at = level_features(levels, unflipped_points, e2i, hw)
                pred_points = detected_points(found, keep, pts, yaw_error, False)
                pred_at = level_features(levels, pred_points, e2i, hw)
                pred_win = {r: level_features(pooled[r], pred_points, e2i, hw)[0] for r in WINDOWS}
                pred_win["3_unflipped"] = level_features(pooled[3], unflipped_points, e2i, hw)[0]
                px_error = pixel_error(pred_points, torch.cat(pts), e2i, hw)
            start = 0
            for k, (a, labels, dist) in enumerate(keep):
                rows = slice(start, start + len(pts[k]))
                start += len(pts[k])
                if found is not None and found[k] is None:
                    continue  # the detector missed it
                c = len(every) - len(keep) + k  # its centre's row
                sample = {
                    "scene": info.scene_name, "label": a.label, "distance_m": dist, "labels": labels,
                    "pixels": pixels[rows].reshape(-1).numpy(), "fpn0": at[0][rows].reshape(-1).numpy(),
                    "fpn_all": torch.cat([f[rows] for f in at], dim=-1).reshape(-1).numpy(),
                    "centre": torch.cat([f[c] for f in at]).numpy(), "fpn0_win2": win_at[rows].reshape(-1).numpy(),
                    **{f"fpn0_shift{d:g}": f[rows].reshape(-1).numpy() for d, f in shift_at.items()}}
                if found is not None:
                    sample["fpn_pred"] = torch.cat([f[rows] for f in pred_at], dim=-1).reshape(-1).numpy()
                    sample["fpn_pred_unflipped"] = torch.cat([f[rows] for f in unflipped_at], dim=-1).reshape(-1).numpy()
                    sample["queries"] = found[k][1]
                    sample["fpn0_pred"] = pred_at[0][rows].reshape(-1).numpy()
                    for r, f in pred_win.items():
                        sample[f"fpn0_pred_win{r}"] = f[rows].reshape(-1).numpy()
                    sample["yaw_error"] = yaw_error[k]
                    sample["lamp_px_error"] = float(px_error[rows].nanmedian())  # NaN: no point seen
                samples.append(sample)
            if progress and frames % 100 == 0:
                print(f"  {frames} frames, {len(samples)} samples", file=sys.stderr, flush=True)
    return samples


FEATURE_SETS = ("pixels", "fpn0", "fpn_all", "centre", "fpn0_win2", *(f"fpn0_shift{d:g}" for d in SHIFTS_M))
DETECTION_SETS = ("fpn_pred", "fpn_pred_unflipped", "queries", "fpn0_pred",
                  *(f"fpn0_pred_win{r}" for r in WINDOWS), "fpn0_pred_win3_unflipped")


def yaw_errors(samples: list[dict], label: int, max_m: float = 30.0) -> dict | None:
    """|detected yaw - GT heading| [rad] of the matched agents of class ``label`` within ``max_m``:
    mean, median and the shares beyond 30, 90 and 150 degrees (None without detections)."""
    e = np.abs([s["yaw_error"] for s in samples if "yaw_error" in s and s["label"] == label and s["distance_m"] < max_m])
    if not len(e):
        return None
    return {"n": int(len(e)), "mean": float(e.mean()), "median": float(np.median(e)),
            **{f"over_{d}deg": float(np.mean(e > np.radians(d))) for d in (30, 90, 150)}}


def lamp_pixel_errors(samples: list[dict], label: int, max_m: float = 30.0) -> dict | None:
    """The matched agents' ``lamp_px_error`` [px] (class ``label``, within ``max_m``, where a camera sees
    both): n, quartiles, and the shares beyond 4 and 8 px (one and two cells of the stride-4 level);
    None without detections."""
    e = np.array([s["lamp_px_error"] for s in samples
                  if s["label"] == label and s["distance_m"] < max_m and np.isfinite(s.get("lamp_px_error", np.nan))])
    if not len(e):
        return None
    q25, q50, q75 = np.percentile(e, [25, 50, 75])
    return {"n": int(len(e)), "q25": float(q25), "median": float(q50), "q75": float(q75),
            "over_4px": float(np.mean(e > 4)), "over_8px": float(np.mean(e > 8))}


def report(fit: list[dict], evaluate: list[dict], l2: float, bands_kept: tuple[str, ...] | None = None,
           feature_sets: tuple[str, ...] = FEATURE_SETS) -> dict:
    """task -> band -> ``probe_task`` over ``feature_sets`` (the bands named in ``bands_kept``:
    all of ``BANDS`` when None)."""
    out = {}
    for name in PROBED:
        task, bands = TASKS[name], {}
        for band, lo, hi in BANDS:
            if bands_kept is not None and band not in bands_kept:
                continue
            sets = []
            for samples in (fit, evaluate):
                sel = [s for s in samples if name in s["labels"] and lo <= s["distance_m"] < hi]
                feats = {f: np.array([s[f] for s in sel], dtype=np.float64).reshape(len(sel), -1) for f in feature_sets}
                sets.append((feats, np.array([s["labels"][name] for s in sel], dtype=np.int64)))
            (ff, yf), (fe, ye) = sets
            if len(yf) and len(ye):
                bands[band] = probe_task(ff, yf, fe, ye, task.classes, l2)
        out[name] = {"classes": list(task.classes), "bands": bands}
    return out


def table(tasks: dict, sets: tuple[str, ...] = FEATURE_SETS) -> str:
    """Markdown: per task and band, eval n, chance and each feature set's balanced accuracy."""
    lines = ["| task | band [m] | eval n (per class) | chance | " + " | ".join(sets) + " |",
             "|---|---|---|---:|" + "---:|" * len(sets)]
    for name, t in tasks.items():
        for band, r in t["bands"].items():
            counts = "/".join(str(v) for v in r["eval_counts"].values())
            accs = ["–" if r.get(f) is None else f"{r[f]['balanced_accuracy']:.2f}" for f in sets]
            chance = "–" if r["chance"] is None else f"{r['chance']:.2f}"
            lines.append(f"| {name} | {band} | {r['eval_n']} ({counts}) | {chance} | " + " | ".join(accs) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, type=Path, help="perception weights or a ViP3D checkpoint")
    p.add_argument("--data", required=True, type=Path, help="SimScenes dataset root (with simscenes_cues.json)")
    p.add_argument("--feature-cache", type=Path, default=None, help="a feature cache folder of the same weights")
    p.add_argument("--detections", action="store_true",
                   help="run the detector too: keep the GT agents it matches, probe its box's lamps and its queries")
    p.add_argument("--min-score", type=float, default=DETECTION_MIN_SCORE,
                   help=f"--detections: keep detections scoring at least this (default {DETECTION_MIN_SCORE})")
    p.add_argument("--split-fit", default="train")
    p.add_argument("--split-eval", default="val")
    p.add_argument("--max-scenes", type=int, default=None, help="at most this many scenes of each split")
    p.add_argument("--l2", type=float, default=1e-2, help="the probes' L2 penalty (vip3d probe's default)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--bands", default=None,
                   help="comma-separated bands to probe (default every one of vip3d probe's: "
                        + ", ".join(b for b, _, _ in BANDS) + "); each probe of 3000 features takes minutes")
    p.add_argument("--sets", default=None,
                   help="comma-separated feature sets to probe (default all: " + ", ".join(FEATURE_SETS + DETECTION_SETS) + ")")
    p.add_argument("--out", type=Path, default=None, help="report JSON to write")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    bands = None if args.bands is None else tuple(b.strip() for b in args.bands.split(","))
    unknown = sorted(set(bands or ()) - {b for b, _, _ in BANDS})
    if unknown:
        sys.exit(f"--bands: unknown band(s) {', '.join(unknown)}; choose from {', '.join(b for b, _, _ in BANDS)}")
    reader = NuScenesReader(args.data)
    if not reader.cues:
        sys.exit(f"{args.data}: no cue tables (simscenes_cues.json): a SimScenes dataset is needed")
    model, cfg = load_checkpoint(args.checkpoint, "cpu")
    model.eval()
    source = FrozenFeatures(model) if args.feature_cache is None else FeatureCache(args.feature_cache, model)
    detector = None
    sets = FEATURE_SETS
    if args.detections:
        model.use_feature_source(source)  # the detector reads the same (cached) features
        detector, sets = DetectionPipeline(model, args.min_score), FEATURE_SETS + DETECTION_SETS
    if args.sets is not None:
        wanted = tuple(f.strip() for f in args.sets.split(","))
        bad = sorted(set(wanted) - set(sets))
        if bad:
            sys.exit(f"--sets: unknown feature set(s) {', '.join(bad)} (without --detections: "
                     f"{', '.join(FEATURE_SETS)}; with it also {', '.join(DETECTION_SETS)})")
        sets = wanted
    watch_rad, _ = watch_traffic_rad(reader.meta_dir)
    gt = GroundTruth(reader, future_steps=1)
    scenes = {role: split_scene_names(reader, split)[:args.max_scenes]
              for role, split in (("fit", args.split_fit), ("eval", args.split_eval))}
    fit = collect(model, cfg, reader, gt, scenes["fit"], source, watch_rad, True, detector)
    evaluate = collect(model, cfg, reader, gt, scenes["eval"], source, watch_rad, True, detector)
    print(f"{len(fit)} + {len(evaluate)} samples in {time.perf_counter() - t0:.0f} s; fitting the probes",
          file=sys.stderr, flush=True)
    tasks = report(fit, evaluate, args.l2, bands, sets)
    print(f"lamp probes: {args.checkpoint} on {args.data}: fit {len(scenes['fit'])} scenes ({len(fit)} samples), "
          f"eval {len(scenes['eval'])} ({len(evaluate)}); {time.perf_counter() - t0:.0f} s, {args.threads} thread(s)")
    print(table(tasks, sets))
    classes = ((0, "vehicle"), (1, "pedestrian"))
    yaw = px = None
    if detector is not None:
        yaw = {role: {name: yaw_errors(part, label) for label, name in classes}
               for role, part in (("fit", fit), ("eval", evaluate))}
        px = {role: {name: lamp_pixel_errors(part, label) for label, name in classes}
              for role, part in (("fit", fit), ("eval", evaluate))}
        v = yaw["eval"]["vehicle"]
        if v is not None:
            print(f"detected cars within 30 m (eval): |yaw error| mean {v['mean']:.3f} rad, median {v['median']:.3f}; "
                  f"beyond 90 deg {v['over_90deg']:.3f}, beyond 150 deg {v['over_150deg']:.3f}")
        for name, e in px["eval"].items():
            if e is not None:
                print(f"detected {name}s within 30 m (eval): lamp points' pixel error median {e['median']:.1f} px "
                      f"(quartiles {e['q25']:.1f}-{e['q75']:.1f}, n {e['n']}); beyond 4 px {e['over_4px']:.2f}, "
                      f"beyond 8 px {e['over_8px']:.2f}")
    if args.out is not None:
        meta = {"checkpoint": str(args.checkpoint), "data": str(args.data), "scenes": scenes, "patch_px": PATCH,
                "categories": PROBED_CATEGORIES, "head_point_box_units": HEAD, "l2": args.l2,
                "feature_dims": {name: {f: next((int(x[f].shape[0]) for x in fit if x["label"] == label), None)
                                        for f in sets} for label, name in ((0, "vehicle"), (1, "pedestrian"))},
                "detections": args.detections, "min_score": args.min_score if args.detections else None,
                "yaw_error_within_30m": yaw, "lamp_px_error_within_30m": px, "shifts_m": SHIFTS_M,
                "seconds": time.perf_counter() - t0, "threads": args.threads}
        write_text_atomic(args.out, json.dumps({"meta": meta, "tasks": tasks}, indent=1))


if __name__ == "__main__":
    main()
