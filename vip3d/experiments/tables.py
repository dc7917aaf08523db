"""The tables of `vip3d experiments` (vip3d.experiments.grid): each row's metrics over seeds, the
issue's expected outcomes paired within a seed, and the Markdown of Tables 1-4 and the cue ablation."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from vip3d.evaluate import POPULATION, SUBSETS
from vip3d.experiments.options import OTHER_MODELS
from vip3d.metrics.epa import EPACounts

METRICS = ("minADE", "minADE_full", "minFDE", "MR", "EPA")

DECOMPOSITION = tuple(f"{c} {part}" for c in ("vehicle", "pedestrian")
                      for part in ("EPA", "match", "hit", "FP penalty"))
#: the range bands of `vip3d eval`'s by_range ("30+": to the class range, 50 m / 40 m)
RANGE_BANDS = ("0-20", "20-30", "30+")
RANGE_DECOMPOSITION = tuple(f"{m} {band}" for m in DECOMPOSITION for band in RANGE_BANDS)
#: the bands [m] of how far a GT agent moves over the horizon (`vip3d eval`'s by_motion)
MOTION_BANDS = ("0-1", "1-4", "4-10", "10+")
MOTION_HIT = tuple(f"{c} hit moved {band}" for c in ("vehicle", "pedestrian") for band in MOTION_BANDS)
MOTION_DECOMPOSITION = tuple(f"{c} {part} moved {band}" for c in ("vehicle", "pedestrian")
                             for part in ("match", "hit") for band in MOTION_BANDS)


def epa_decomposition(metrics: dict) -> dict:
    """Per class, EPA = match x hit - FP penalty, from the counts of one `vip3d eval` output.

    match: matched GT agents with a full future / GT agents with a full future (detection and
    tracking); hit: of those, the share whose best mode ends within the hit threshold (1 - MR: the
    trajectories); FP penalty: alpha x unmatched predictions / all GT agents. None where undefined.
    The same per range band ("vehicle match 0-20", ...) where the output has ``by_range``, and match
    and hit by how far the GT agent moves ("vehicle hit moved 4-10", ...) where it has ``by_motion``.
    """
    alpha = metrics["meta"]["config"]["epa"]["fp_penalty"]
    out = {}
    for c, x in metrics["per_class"].items():
        out[f"{c} EPA"] = x["EPA"]
        for part, v in EPACounts(**x["counts"]).decomposition(alpha).items():
            out[f"{c} {part}"] = None if np.isnan(v) else v
        for key, b in x.get("by_range", {}).items():  # "0-20", "20-30", "30-50" (or "30-40"), "0-30"
            band = "30+" if key.startswith("30-") else key
            if band not in RANGE_BANDS:
                continue
            for part, v in (("EPA", b["EPA"]), *EPACounts(**b["counts"]).decomposition(alpha).items()):
                out[f"{c} {part} {band}"] = None if v is None or np.isnan(v) else v
        for band, b in x.get("by_motion", {}).items():
            for part in ("match", "hit"):
                out[f"{c} {part} moved {band}"] = None if b[part] is None or np.isnan(b[part]) else b[part]
    return out


def summarise(results: list[dict]) -> dict:
    """Mean and std over seeds of each metric (class-averaged) and of the EPA decomposition, per subset."""
    out = {"n": 0, "failed": [r.get("reason") for r in results if r.get("status") == "failed"]}
    done = [r for r in results if r.get("status") == "done"]
    out["n"] = len(done)
    for subset in SUBSETS:
        scored = [r[subset] for r in done if subset in r]
        vals = {m: [x["mean"][m] for x in scored if x["mean"].get(m) is not None] for m in (*METRICS, "AMOTA", "mAP")}
        parts = [epa_decomposition(x) for x in scored if "per_class" in x]
        parted = (*DECOMPOSITION, *RANGE_DECOMPOSITION, *MOTION_DECOMPOSITION)
        vals.update({m: [d[m] for d in parts if d.get(m) is not None] for m in parted})
        out[subset] = {m: {"mean": float(np.mean(v)) if v else None,
                           "std": float(np.std(v, ddof=1)) if len(v) > 1 else (0.0 if v else None), "n": len(v)}
                       for m, v in vals.items()}
        for m, key in POPULATION.items():  # how many agents each figure averages: classes summed, mean over seeds
            agents = [sum(c["counts"][key] for c in x["per_class"].values()) for x in scored
                      if "per_class" in x and all(key in c.get("counts", {}) for c in x["per_class"].values())]
            out[subset][m]["agents"] = float(np.mean(agents)) if agents else None
    return out


TRADITIONAL = (("traditional-kf", "Kalman filter"), ("traditional-centerpoint", "CenterPoint"))


def _epa(result: dict | None, subset: str) -> float | None:
    if result is None or result.get("status") != "done" or subset not in result:
        return None
    return result[subset]["mean"].get("EPA")


def _gaps(rows: dict[str, dict[int, dict]], a: str, b: str, subset: str) -> dict[int, float]:
    """Per seed: EPA of row ``a`` minus row ``b`` on ``subset`` (the seeds where both finished)."""
    out = {}
    for seed, result in rows.get(a, {}).items():
        x, y = _epa(result, subset), _epa(rows.get(b, {}).get(seed), subset)
        if x is not None and y is not None:
            out[seed] = x - y
    return out


def _minus(a: dict[int, float], b: dict[int, float]) -> dict[int, float]:
    return {seed: a[seed] - b[seed] for seed in a if seed in b}


def _std(values) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def expected_outcomes(rows: dict[str, dict[int, dict]]) -> list[dict]:
    """The issue's three expected outcomes, as EPA differences paired within each seed.

    Within a seed both pipelines run the seed's detector, so the difference of the two EPAs is what
    the trajectory side (and tracking) changes. Per traditional pipeline:
      1. ViP3D - traditional on all agents
      2. that gap on ambiguous (and on cued) agents minus on all agents (a larger gap where cues matter)
      3. that gap with cues shown minus with cues hidden, on all, ambiguous and cued agents (it shrinks)
    An outcome holds when its mean over seeds is positive and above the seed-to-seed spread: the
    largest sample std over the paired seeds of the difference itself and of every EPA that enters
    it (so a gap must beat what one training to the next changes); fewer than two seeds cannot tell.
    """
    out = []
    for trad, name in TRADITIONAL:
        gaps = {(sfx, s): _gaps(rows, f"vip3d{sfx}", f"{trad}{sfx}", s) for sfx in ("", "@hidden") for s in SUBSETS}
        shown_all = ("", "all")
        for outcome, a, b in (
                ("1. ViP3D - traditional, all agents", shown_all, None),
                ("2. gap on ambiguous agents - gap on all", ("", "ambiguous"), shown_all),
                ("2. gap on cued agents - gap on all", ("", "cued"), shown_all),
                ("3. gap with cues shown - hidden, all agents", shown_all, ("@hidden", "all")),
                ("3. gap with cues shown - hidden, ambiguous agents", ("", "ambiguous"), ("@hidden", "ambiguous")),
                ("3. gap with cues shown - hidden, cued agents", ("", "cued"), ("@hidden", "cued"))):
            values = gaps[a] if b is None else _minus(gaps[a], gaps[b])
            seeds = sorted(values)
            v = [values[s] for s in seeds]
            epas = [[_epa(rows[f"{r}{sfx}"][seed], subset) for seed in seeds]
                    for sfx, subset in (a,) + (() if b is None else (b,)) for r in ("vip3d", trad)] if v else []
            mean = float(np.mean(v)) if v else None
            spread = max(_std(x) for x in [v, *epas]) if v else None
            holds = None if len(v) < 2 else bool(mean > 0 and mean > spread)
            out.append({"outcome": outcome, "traditional": name, "per_seed": {s: values[s] for s in seeds},
                        "mean": mean, "std": _std(v) if v else None, "spread": spread, "holds": holds})
    return out


#: an eval cell's name: its row's label, the dataset tag and the seed (GridCells.evaluate)
_EVAL_NAME = re.compile(r"^(?P<label>.+)-(?P<data>cues|hidden)-s(?P<seed>\d+)$")
#: eval cells whose row the grid names otherwise (Tables 3-4's traditional pipelines run the CenterPoint tracker)
_EVAL_ROW = {f"traditional-centerpoint-{row}": f"traditional-{row}" for _, row in OTHER_MODELS}


def eval_rows(folder: Path) -> tuple[dict[str, dict[int, dict]], dict[str, dict[str, dict]]]:
    """The finished eval cells of a results folder, as the grid's rows (row -> seed -> eval cell; a
    cues-hidden row ends in ``@hidden``), and per row the dataset fingerprint each was scored on.

    Read from ``folder/cells/eval-*/`` (cell.json and done.json), so cells of an older grid or of
    another config are found as they are; an unreadable record is an error naming its file."""
    rows: dict[str, dict[int, dict]] = {}
    data: dict[str, dict[str, dict]] = {}
    cells = Path(folder) / "cells"
    if not cells.is_dir():
        raise FileNotFoundError(f"{folder}: no cells/ folder (not a `vip3d experiments` results folder)")
    for cell_dir in sorted(cells.glob("eval-*")):
        done = cell_dir / "done.json"
        if not done.is_file():
            continue
        try:
            record, result = json.loads((cell_dir / "cell.json").read_text()), json.loads(done.read_text())
            name, fingerprint = record["name"], record["spec"]["data"]
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f"{cell_dir}: not an eval cell's record ({type(err).__name__}: {err})") from err
        m = _EVAL_NAME.match(name)
        if m is None:
            raise ValueError(f"{cell_dir / 'cell.json'}: eval cell name {name!r} is not LABEL-(cues|hidden)-sSEED")
        row = _EVAL_ROW.get(m["label"], m["label"]) + ("" if m["data"] == "cues" else "@hidden")
        rows.setdefault(row, {})[int(m["seed"])] = result
        if data.setdefault(row, {}).setdefault(m["data"], fingerprint) != fingerprint:
            raise ValueError(f"{cell_dir}: scored on another {m['data']!r} dataset than the other seeds of row "
                             f"{row} in {folder} (their fingerprints differ)")
    return rows, data


def paired_rows(vip3d_folder: Path, traditional_folder: Path) -> dict[str, dict[int, dict]]:
    """The rows of expected_outcomes with ViP3D's (``vip3d*``, ``trajectories*``) from one results folder
    and the traditional pipelines' (``traditional-*``) from another: the outcomes of a ViP3D trained on
    another config than the detector it is compared with. Both must be scored on the same datasets."""
    rows: dict[str, dict[int, dict]] = {}
    seen: dict[str, tuple[str, dict]] = {}  # dataset tag -> (row, fingerprint) of the first row scored on it
    for folder, prefixes in ((vip3d_folder, ("vip3d", "trajectories")), (traditional_folder, ("traditional-",))):
        found, data = eval_rows(folder)
        for row in (r for r in found if r.startswith(prefixes)):
            rows[row] = found[row]
            for tag, fingerprint in data[row].items():
                first = seen.setdefault(tag, (f"{folder}: {row}", fingerprint))
                if first[1] != fingerprint:
                    raise ValueError(f"{folder}: row {row} was scored on another {tag!r} dataset than {first[0]} "
                                     "(their fingerprints differ): the pairs would not compare like with like")
    return rows


def outcomes_table(outcomes: list[dict]) -> str:
    """The Markdown of expected_outcomes' list: one line per outcome and traditional pipeline."""
    lines = ["### Expected outcomes: EPA differences paired within a seed", "",
             "Both pipelines of a seed run that seed's detector. Holds: the mean over seeds is positive and "
             "above the seed-to-seed spread (the largest std over the seeds of the difference and of each EPA "
             "in it); it cannot be told from fewer than two seeds.", "",
             "| outcome | traditional | per seed | mean ± std | spread | holds |", "|---|---|---|---:|---:|---|"]
    for o in outcomes:
        seeds = ", ".join(f"s{s} {v:+.3f}" for s, v in o["per_seed"].items()) or "–"
        if o["mean"] is None:
            stats, spread = "–", "–"
        else:
            stats, spread = f"{o['mean']:+.3f} ± {o['std']:.3f}", f"{o['spread']:.3f}"
        holds = {None: "cannot tell", True: "yes", False: "no"}[o["holds"]]
        lines.append(f"| {o['outcome']} | {o['traditional']} | {seeds} | {stats} | {spread} | {holds} |")
    return "\n".join(lines) + "\n"


def _cell(summary: dict | None, metric: str, subset: str = "all") -> str:
    if summary is None or summary["n"] == 0:
        return "failed" if summary and summary["failed"] else "–"
    s = summary[subset][metric]
    if s["mean"] is None:
        return "–"
    digits = 2 if metric in ("minADE", "minADE_full", "minFDE") else 3
    agents = f"; {s['agents']:.0f} agents" if s.get("agents") is not None else ""
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f} ({s['n']}{agents})"


def _table(title: str, rows: list[tuple[str, str]], summary: dict, metrics=METRICS, subset: str = "all") -> str:
    lines = [f"### {title}", "", "| pipeline | " + " | ".join(metrics) + " |", "|---|" + "---:|" * len(metrics)]
    for label, key in rows:
        lines.append(f"| {label} | " + " | ".join(_cell(summary.get(key), m, subset) for m in metrics) + " |")
    return "\n".join(lines) + "\n"


def _range_table(title: str, rows: list[tuple[str, str]], summary: dict) -> str:
    """One row per pipeline and range band, the decomposition of each class as columns."""
    lines = [f"### {title}", "", "| pipeline | range [m] | " + " | ".join(DECOMPOSITION) + " |",
             "|---|---|" + "---:|" * len(DECOMPOSITION)]
    for label, key in rows:
        for band in RANGE_BANDS:
            lines.append(f"| {label} | {band} | "
                         + " | ".join(_cell(summary.get(key), f"{m} {band}") for m in DECOMPOSITION) + " |")
    return "\n".join(lines) + "\n"


def wall_time_by_kind(cells: dict[str, dict]) -> dict[str, dict]:
    """Per kind of cell (model, detector, predictor, eval): how many finished and their wall time [h] in
    all; a resumed training counts its whole run (``train_seconds``: the time up to its last checkpoint
    plus the resume's), every other cell its ``seconds``."""
    out: dict[str, dict] = {}
    for key, cell in cells.items():
        if cell.get("status") != "done":
            continue
        seconds = cell.get("train_seconds") or cell.get("seconds") or 0.0
        row = out.setdefault(key.split("/")[0], {"cells": 0, "hours": 0.0})
        row["cells"] += 1
        row["hours"] += seconds / 3600
    return out


def _wall_time_table(cells: dict[str, dict]) -> str:
    lines = ["### Wall time by kind of cell (the finished cells of these tables, on the machines that ran them)", "",
             "| kind | cells | hours | hours per cell |", "|---|---:|---:|---:|"]
    for kind, row in sorted(wall_time_by_kind(cells).items()):
        lines.append(f"| {kind} | {row['cells']} | {row['hours']:.2f} | {row['hours'] / row['cells']:.2f} |")
    return "\n".join(lines) + "\n"


def _footing(report: dict) -> str:
    """Where the grid's models start from: a line for the tables' header."""
    steps = report.get("max_steps") or "the preset's"
    if not report.get("init"):
        return (f"Every model trained from random weights for {steps} steps; the traditional pipelines run the "
                "default ViP3D model's detector.\n\n")
    sha = f" (sha256 {report['init_sha256'][:12]})" if report.get("init_sha256") else ""
    frozen = (", its backbone and FPN frozen (their features read from a cache, `--feature-cache`)"
              if report.get("frozen_backbone") else "")
    return (f"Equal compute from the same start: every ViP3D model fine-tuned from `{report['init']}`{sha}{frozen} "
            f"for {steps} steps; the traditional pipelines' detector the same weights{' frozen alike' if frozen else ''} "
            f"fine-tuned for {steps} steps with the detection losses alone (single-frame, `vip3d train --stage "
            "perception`, the same learning rates); their predictors trained on ground-truth trajectories.\n\n")


def format_tables(summary: dict, report: dict) -> str:
    """The Markdown of tables.md: its header, Tables 1-4 and the cue ablation (result_tables), the
    expected outcomes, the wall time and the cells that did not finish."""
    head = (f"# ViP3D on SimScenes: preset {report['preset']}, seeds {report['seeds']}\n\n"
            "Each cell: mean ± std over seeds (number of seeds that finished); metrics averaged over vehicle "
            f"and pedestrian; horizon {report['eval_future_steps']} keyframes; EPA with alpha 0.5 and 2 m "
            "thresholds; MR: minFDE > 2 m on matched agents. Agents counted (after the seeds, classes summed, mean "
            "over seeds): minADE over every matched GT agent with at least one annotated future step, as ViP3D's "
            "reference code; minADE_full, minFDE and MR over the matched agents with a full future; EPA over the GT "
            "agents with a full future.\n\n" + _footing(report))
    failed = sorted({f"- {k}: {v.get('reason')}" for k, v in report["cells"].items() if v.get("status") == "failed"})
    tail = ("\n### Cells that did not finish\n\n" + "\n".join(failed) + "\n") if failed else ""
    parts = [result_tables(summary)]
    if report.get("outcomes"):
        parts.append(outcomes_table(report["outcomes"]))
    parts.append(_wall_time_table(report["cells"]))
    return head + "\n".join(parts) + tail


def result_tables(summary: dict) -> str:
    """The Markdown of Tables 1-4, where EPA comes from, the cue ablation and cue supervision, from
    ``summary`` (row -> summarise of its seeds); a row not in it reads as "–"."""
    t1 = _table("Table 1: traditional pipeline vs ViP3D",
                [("Traditional (detector -> Kalman filter -> predictor)", "traditional-kf"),
                 ("Traditional (detector -> CenterPoint tracker -> predictor)", "traditional-centerpoint"),
                 ("Traditional (detector + its cue attributes -> Kalman filter -> predictor reading them)",
                  "traditional-kf+cues"),
                 ("ViP3D (queries)", "vip3d")], summary, (*METRICS, "AMOTA", "mAP"))
    t2 = _table("Table 2: prediction inputs",
                [("Agent trajectories (not differentiable)", "trajectories"),
                 ("Agent trajectories + agent queries (not differentiable)", "trajectories+queries"),
                 ("ViP3D: agent queries (differentiable)", "vip3d")], summary)
    t2 += "\n" + _table("Where the trajectories miss: hit by how far the GT agent moves over the horizon [m] "
                        "(the same tracks in Table 2's rows; the Kalman filter pipeline's for comparison)",
                        [("Agent trajectories", "trajectories"), ("Agent trajectories + agent queries",
                                                                  "trajectories+queries"),
                         ("ViP3D: agent queries", "vip3d"), ("Traditional (Kalman filter)", "traditional-kf")],
                        summary, MOTION_HIT)
    t3 = _table("Table 3: trajectory decoders",
                [("Goal (TNT): traditional", "traditional-goal"), ("Goal (TNT): ViP3D", "vip3d-goal"),
                 ("Heatmap (HOME): traditional", "traditional-heatmap"), ("Heatmap (HOME): ViP3D", "vip3d-heatmap")],
                summary)
    t4 = _table("Table 4: view of trajectory prediction",
                [("Egocentric: traditional", "traditional-egocentric"), ("Egocentric: ViP3D", "vip3d-egocentric"),
                 ("Allocentric: traditional", "traditional-centerpoint"), ("Allocentric: ViP3D", "vip3d")], summary)
    where = _table("Where EPA comes from: EPA = match x hit - FP penalty, per class (Table 1's pipelines, all agents)",
                   [("Traditional (Kalman filter)", "traditional-kf"),
                    ("Traditional (CenterPoint)", "traditional-centerpoint"), ("ViP3D", "vip3d")],
                   summary, DECOMPOSITION)
    where += ("\nmatch: matched agents / GT agents with a full future (detection and tracking); hit: of those, "
              "the share whose best mode ends within 2 m (1 - MR: the trajectories); FP penalty: alpha x unmatched "
              "predictions / GT agents.\n")
    where += "\n" + _range_table("Where EPA comes from, by distance from the ego (GT agents and unmatched predictions "
                                 "each in the band of its own distance; the FP penalty over the band's GT agents)",
                                 [("Traditional (Kalman filter)", "traditional-kf"), ("ViP3D", "vip3d")], summary)
    sup = _table("Cue supervision: does telling the backbone where to look matter (ViP3D, cues shown)",
                 [("perception trained with cue supervision (the default)", "vip3d"),
                  ("perception trained without cue supervision", "vip3d-no-cue-init"),
                  ("with cue supervision, its loss kept on while fine-tuning", "vip3d-cue-loss"),
                  ("the same, each lamp keypoint searching a window of the finest level", "vip3d-lamp-window")], summary)
    cue_rows = [("cues shown: traditional", "traditional-centerpoint"), ("cues shown: ViP3D", "vip3d"),
                ("cues hidden: traditional", "traditional-centerpoint@hidden"), ("cues hidden: ViP3D", "vip3d@hidden")]
    cues = _table("Cue ablation: all agents", cue_rows, summary)
    amb = _table("Cue ablation: agents whose intent is ambiguous from motion", cue_rows, summary, subset="ambiguous")
    cued = _table("Cue ablation: ambiguous agents that show a cue (turn signal on, pedestrian head yaw)", cue_rows,
                  summary, subset="cued")
    return "\n".join([t1 + "\n" + where, t2, t3, t4, cues, amb, cued, sup])
