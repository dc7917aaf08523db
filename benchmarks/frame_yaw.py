"""Is the box's yaw what a prediction head loses moving agents on? Hit share by yaw error.

For every GT agent with a full future that moves at least ``--min-move`` m over the horizon and is
matched (as EPA matches, ``FrameMatch``) to a prediction of a results file, the angle between the
matched box's yaw and the agent's direction of motion (its centre now to its centre at the horizon),
banded; per band and class, how many agents, the share whose best mode ends within 2 m and how far
along the agent's move the best mode ends (median share of the move: below 1, it falls short). A head
that predicts in the box's frame and hits about as often at every error has learned the motion from
elsewhere; one whose hits fall with the error predicts along the box. A box's yaw is taken mod pi
as well (a box reversed end for end is the same box), printed beside it.

    python benchmarks/frame_yaw.py --data DIR --results A/results.json [B/results.json ...]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vip3d.data.ground_truth import GroundTruth
from vip3d.evaluate import EvalConfig, gt_arrays
from vip3d.metrics.detection import quaternion_yaws
from vip3d.metrics.epa import FrameMatch
from vip3d.metrics.results_file import CLASS_NAMES, load_results

EDGES_DEG = (0.0, 30.0, 60.0, 120.0, 180.0)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles [rad] -> their magnitude in [0, 180] degrees."""
    return np.abs(np.degrees((a + np.pi) % (2 * np.pi) - np.pi))


def yaw_errors(results_path: Path, gt: GroundTruth, split: str, min_move_m: float, cfg: EvalConfig) -> dict:
    """Per class: (yaw error [deg], yaw error mod 180 [deg], hit, the best mode's endpoint along the GT
    move as a share of it: 1 where it ends as far along as the agent) of every moving matched GT agent."""
    results = load_results(results_path)
    t = cfg.future_steps
    out = {name: [] for name in CLASS_NAMES}
    ranges = dict(cfg.class_range_m)
    for token in gt.sample_tokens(split):
        scene = gt.reader.scene(gt.scene_of(token))
        if scene.sample_tokens.index(token) + t > len(scene.sample_tokens) - 1:
            continue  # no full horizon: EPA does not score this sample
        ego_xy = gt.reader.sample(token).T_global_ego[:2, 3]
        pred = results.samples[token]
        for label, name in enumerate(CLASS_NAMES):
            agents, gt_xy = gt_arrays(gt, token, label, ego_xy, ranges[name], cfg)
            keep = ((pred.labels == label) & (pred.scores >= cfg.min_pred_score)
                    & (np.linalg.norm(pred.translation[:, :2] - ego_xy, axis=1) < ranges[name]))
            p = pred.select(keep)
            if not len(agents) or not len(p):
                continue
            fut = np.array([a.future_xy[:t] for a in agents], dtype=np.float64).reshape(-1, t, 2)
            valid = np.array([a.future_valid[:t] for a in agents], dtype=bool).reshape(-1, t)
            frame = FrameMatch.build(p.translation[:, :2], p.trajectories[:, :, :t], gt_xy, fut, valid, cfg.epa)
            yaws = quaternion_yaws(p.rotation)
            for g in np.flatnonzero(frame.full & (frame.matched >= 0)):
                move = fut[g, -1] - gt_xy[g]
                if np.linalg.norm(move) < min_move_m:
                    continue
                err = wrap_deg(np.array(yaws[frame.matched[g]] - np.arctan2(move[1], move[0])))
                ends = p.trajectories[frame.matched[g], :, t - 1]  # (K, 2) the modes' endpoints
                best = ends[np.argmin(np.linalg.norm(ends - fut[g, -1], axis=1))] - gt_xy[g]
                along = float(best @ move / np.linalg.norm(move) ** 2)  # the share of the GT move it covers
                out[name].append((float(err), float(min(err, 180.0 - err)),
                                  bool(frame.fde[g] <= cfg.epa.hit_threshold_m), along))
    return out


def table(rows: list[tuple[float, float, bool]], which: int) -> str:
    """'band: n hit' for the bands of EDGES_DEG on column ``which`` (0: the error, 1: mod 180)."""
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    parts = []
    for lo, hi in zip(EDGES_DEG[:-1], EDGES_DEG[1:]):
        if which == 1 and lo >= 90:
            break
        sel = (a[:, which] >= lo) & (a[:, which] < hi + (1e-9 if hi == 180 else 0))
        hit = f"{a[sel, 2].mean():.2f}" if sel.any() else "-"
        along = f"{np.median(a[sel, 3]):.2f}" if sel.any() else "-"
        parts.append(f"{lo:g}-{hi:g} deg: n {int(sel.sum())} hit {hit} along {along}")
    return "; ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--results", required=True, type=Path, nargs="+")
    ap.add_argument("--split", default="val")
    ap.add_argument("--min-move", type=float, default=1.0, help="GT displacement over the horizon [m] (default 1)")
    args = ap.parse_args()
    gt, cfg = GroundTruth(args.data), EvalConfig()
    for path in args.results:
        errs = yaw_errors(path, gt, args.split, args.min_move, cfg)
        print(f"== {path}")
        for name, rows in errs.items():
            if not rows:
                continue
            a = np.array(rows, dtype=np.float64)
            print(f"  {name}: {len(rows)} moving matched agents, hit {a[:, 2].mean():.2f}, "
                  f"median yaw error {np.median(a[:, 0]):.0f} deg ({np.median(a[:, 1]):.0f} mod 180), the best mode's "
                  f"endpoint along the move: median {np.median(a[:, 3]):.2f} of it")
            print(f"    by yaw error:      {table(rows, 0)}")
            print(f"    by error mod 180:  {table(rows, 1)}")


if __name__ == "__main__":
    main()
