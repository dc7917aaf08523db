"""Benchmark: what each inference-time track rule of a ViP3D checkpoint pays, rule by rule.

For one checkpoint, evaluates on a split (train by default: the rules are chosen on the train split;
the first N scenes by name, to bound the cost) the checkpoint's track rules as trained, then each
rule put back to the paper's alone (``RULES``), then all of them at once ("the paper's tracker":
``TrackRulesConfig()``), then a few birth / miss thresholds on the score the rules read
(``THRESHOLDS``; 0.25 / 0.2 are the demo's). A rule the checkpoint already has at the paper's
setting is skipped (printed as off). Predictions run through ``vip3d.predict`` (PredictRun's
``rule_overrides``, as `vip3d predict --set model.track_rules.FIELD=VALUE`), scores through
``vip3d.evaluate``. ``snap_radius_m`` also runs in training: its row measures the rule switched off
on a model trained with it.

Prints a Markdown table (one row per configuration, EPA's change against "as trained" in a column)
and writes the JSON (after each configuration, atomically: an interrupted run keeps its rows).

    python benchmarks/track_rules.py --checkpoint RUN/checkpoint.pt --data DIR [--split train]
        [--scenes 12] [--threads 1] [--configs NAME ...] --out track_rules.json
"""
from __future__ import annotations

import argparse
import enum
import sys
import tempfile
from dataclasses import asdict, fields
from pathlib import Path

from vip3d.config import BirthPass, ReportedVelocity, RuleScore, TrackRulesConfig
from vip3d.errors import UserError

AS_TRAINED = "as trained"
PAPER = "paper's tracker"
PAPER_RULES = TrackRulesConfig()
#: (name, the fields that put the rule back to the paper's, whether a config already has it off)
RULES = (
    ("snap", {"snap_radius_m": 0.0, "miss_unsnapped": False}, lambda r: r.snap_radius_m == 0),
    ("miss_unsnapped", {"miss_unsnapped": False}, lambda r: not r.miss_unsnapped),
    ("birth_pass", {"birth_pass": BirthPass.JOINT}, lambda r: r.birth_pass is BirthPass.JOINT),
    ("rule_score", {"rule_score": RuleScore.CLASS, "birth_score": PAPER_RULES.birth_score,
                    "miss_score": PAPER_RULES.miss_score}, lambda r: r.rule_score is RuleScore.CLASS),
    ("merge_radius", {"merge_radius_m": 0.0}, lambda r: r.merge_radius_m == 0),
    ("birth_suppress", {"birth_suppress_m": PAPER_RULES.birth_suppress_m},
     lambda r: r.birth_suppress_m == PAPER_RULES.birth_suppress_m),
    ("reid_radius", {"reid_radius_m": 0.0}, lambda r: r.reid_radius_m == 0),
    ("reported_velocity", {"reported_velocity": ReportedVelocity.REGRESSED},
     lambda r: r.reported_velocity is ReportedVelocity.REGRESSED),
)
#: (birth_score, miss_score) pairs swept on the checkpoint's rule score; 0.25 / 0.2: the demo's
THRESHOLDS = ((0.25, 0.2), (0.35, 0.3), (0.55, 0.45))


def configurations(rules: TrackRulesConfig, thresholds=THRESHOLDS) -> tuple[list[tuple[str, dict]], list[str]]:
    """The configurations to run on a checkpoint whose track rules are ``rules``: (name, the
    TrackRulesConfig fields changed) pairs, "as trained" first, and the names of the rules skipped
    as already the paper's (the paper's tracker too where every field already is)."""
    out, skipped = [(AS_TRAINED, {})], []
    for name, change, is_off in RULES:
        if is_off(rules):
            skipped.append(name)
        else:
            out.append((f"no {name}", change))
    paper = {f.name: getattr(PAPER_RULES, f.name) for f in fields(PAPER_RULES)
             if getattr(rules, f.name) != getattr(PAPER_RULES, f.name)}
    if paper:
        out.append((PAPER, paper))
    else:
        skipped.append(PAPER)
    for birth, miss in thresholds:
        if (birth, miss) != (rules.birth_score, rules.miss_score):
            out.append((f"birth / miss {birth} / {miss}", {"birth_score": birth, "miss_score": miss}))
    return out, skipped


def set_items(change: dict) -> tuple[str, ...]:
    """``change`` (TrackRulesConfig field -> value) as `vip3d predict --set` items."""
    def text(v) -> str:
        if isinstance(v, enum.Enum):
            return str(v.value)
        return str(v).lower() if isinstance(v, bool) else repr(v)
    return tuple(f"model.track_rules.{k}={text(v)}" for k, v in change.items())


def run_one(args, scenes: list[str], change: dict, tmp: Path, gt) -> dict:
    """Predict and evaluate one configuration; its row of the table."""
    from vip3d.evaluate import evaluate
    from vip3d.experiments.tables import epa_decomposition
    from vip3d.metrics.results_file import load_results
    from vip3d.predict import PredictRun, predict

    out = tmp / "results.json"
    out.unlink(missing_ok=True)
    items = set_items(change)
    summary = predict(PredictRun(checkpoint=args.checkpoint, data_dir=args.data, out=out, split=args.split,
                                 scenes=tuple(scenes), progress=False, rule_overrides=items))
    m = evaluate(load_results(out), gt, args.split, scenes=scenes)
    row = {"set": list(items), "seconds": summary["seconds"], "seconds_per_frame": summary["seconds_per_frame"],
           "EPA": {c: x["EPA"] for c, x in m["per_class"].items()} | {"mean": m["mean"]["EPA"]},
           "decomposition": epa_decomposition(m)}
    row.update({k: m["mean"].get(k) for k in ("minADE", "minFDE", "MR", "AMOTA", "IDS")})
    row["num_pred"] = sum(x["counts"]["num_pred"] for x in m["per_class"].values())
    return row


def _f(v, pattern: str = "{:.3f}") -> str:
    return "-" if v is None else pattern.format(v)


def markdown(rows: dict) -> str:
    """The table: one row per configuration, EPA mean's change against "as trained"."""
    base = rows.get(AS_TRAINED, {}).get("EPA", {}).get("mean")
    lines = ["| configuration | EPA veh | EPA ped | EPA mean | Δ EPA | veh match / hit / FP | "
             "ped match / hit / FP | minADE | minFDE | MR | AMOTA | IDS | boxes | s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, r in rows.items():
        d = r["decomposition"]
        parts = {c: " / ".join(_f(d[f"{c} {k}"], "{:.2f}") for k in ("match", "hit", "FP penalty"))
                 for c in ("vehicle", "pedestrian")}
        delta = "" if base is None or name == AS_TRAINED else f"{r['EPA']['mean'] - base:+.3f}"
        lines.append(f"| {name} | {_f(r['EPA']['vehicle'])} | {_f(r['EPA']['pedestrian'])} | "
                     f"{_f(r['EPA']['mean'])} | {delta} | {parts['vehicle']} | {parts['pedestrian']} | "
                     f"{_f(r['minADE'], '{:.2f}')} | {_f(r['minFDE'], '{:.2f}')} | {_f(r['MR'])} | "
                     f"{_f(r['AMOTA'])} | {_f(r['IDS'], '{:.0f}')} | {r['num_pred']} | {r['seconds']:.0f} |")
    return "\n".join(lines)


def first_scenes(data: Path, split: str, count: int | None) -> list[str]:
    """The first ``count`` scenes of ``split`` by name (all of them with None)."""
    from vip3d.data.nuscenes_reader import NuScenesReader
    from vip3d.data.splits import nonempty_split

    names = sorted(nonempty_split(NuScenesReader(data), split, "benchmark"))
    return names if count is None else names[:count]


def parse_args(argv=None) -> argparse.Namespace:
    """The benchmark's flags."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, type=Path, help="ViP3D checkpoint (RUN/checkpoint.pt)")
    ap.add_argument("--data", required=True, type=Path, help="dataset root")
    ap.add_argument("--split", default="train", help="split (default train: the rules are chosen on it)")
    ap.add_argument("--scenes", type=int, default=None, help="only the first N scenes of the split by name")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    ap.add_argument("--configs", nargs="*", default=None, metavar="NAME",
                    help="run only these configurations (e.g. 'as trained' \"paper's tracker\")")
    ap.add_argument("--out", required=True, type=Path, help="JSON to write")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    """Run every configuration; print the table; write the JSON."""
    import torch

    from vip3d.checkpoint import checkpoint_config, read_checkpoint
    from vip3d.data.ground_truth import GroundTruth
    from vip3d.files import write_json_atomic

    args = parse_args(argv)
    torch.set_num_threads(max(1, args.threads))
    rules = checkpoint_config(read_checkpoint(args.checkpoint, "cpu"), args.checkpoint).model.track_rules
    configs, skipped = configurations(rules)
    if args.configs is not None:
        unknown = sorted(set(args.configs) - {name for name, _ in configs})
        if unknown:
            raise UserError(f"--configs {unknown[0]!r} is not one of: {', '.join(name for name, _ in configs)}")
        configs = [(name, change) for name, change in configs if name in args.configs]
    for name in skipped:
        print(f"{name}: off in the checkpoint already (the paper's setting), skipped")
    scenes = first_scenes(args.data, args.split, args.scenes)
    gt = GroundTruth(args.data)
    meta = {"checkpoint": str(args.checkpoint), "data": str(args.data), "split": args.split, "scenes": scenes,
            "threads": args.threads, "rules_as_trained": _plain(asdict(rules)), "skipped": skipped}
    rows: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, change in configs:
            rows[name] = run_one(args, scenes, change, Path(tmp), gt)
            print(f"{name}: EPA {rows[name]['EPA']['mean']:.3f} ({rows[name]['seconds']:.0f} s)", flush=True)
            write_json_atomic(args.out, {"meta": meta, "rows": rows})
    print(markdown(rows))
    return 0


def _plain(d: dict) -> dict:
    return {k: v.value if isinstance(v, enum.Enum) else v for k, v in d.items()}


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as err:
        print(f"track_rules: error: {err}", file=sys.stderr)
        sys.exit(2)
