"""The expected outcomes of `vip3d experiments` with ViP3D's rows from one results folder and the
traditional pipelines' from another (a ViP3D trained on another config than the detector it is
compared with: e.g. `results/pretrained-frozen-agentmap-4800` against `results/pretrained-frozen`):

    .venv/bin/python scripts/paired_outcomes.py --vip3d results/A --traditional results/B [--out FILE.md]

Prints (or writes to FILE.md) each paired row's EPA per seed on all / ambiguous / cued agents, the
outcomes table (vip3d.experiments.tables.expected_outcomes) and Tables 1-4 with the cue ablation over
the seeds that finished, as tables.md writes them for one folder (result_tables).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from vip3d.evaluate import SUBSETS
from vip3d.experiments.tables import expected_outcomes, outcomes_table, paired_rows, result_tables, summarise
from vip3d.files import write_text_atomic


def epa_table(rows: dict[str, dict[int, dict]]) -> str:
    """Markdown: one line per row and subset, the EPA of each seed that finished."""
    seeds = sorted({s for r in rows.values() for s in r})
    lines = ["| row | agents | " + " | ".join(f"s{s}" for s in seeds) + " |", "|---|---|" + "---:|" * len(seeds)]
    for row in sorted(rows):
        for subset in SUBSETS:
            cells = [rows[row].get(s, {}).get(subset, {}).get("mean", {}).get("EPA") for s in seeds]
            if any(c is not None for c in cells):
                lines.append(f"| {row} | {subset} | " + " | ".join("–" if c is None else f"{c:.3f}" for c in cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vip3d", required=True, type=Path, help="results folder of the ViP3D rows")
    p.add_argument("--traditional", required=True, type=Path, help="results folder of the traditional rows")
    p.add_argument("--out", type=Path, default=None, help="Markdown file to write instead of printing")
    args = p.parse_args()
    rows = paired_rows(args.vip3d, args.traditional)
    text = (f"# ViP3D rows of `{args.vip3d}`, traditional rows of `{args.traditional}`\n\n"
            f"Written by `scripts/paired_outcomes.py --vip3d {args.vip3d} --traditional {args.traditional}`.\n\n"
            "### EPA per seed\n\n" + epa_table(rows) + "\n" + outcomes_table(expected_outcomes(rows)) + "\n"
            "## Tables over the seeds that finished (each cell: mean ± std (seeds; agents))\n\n"
            + result_tables({row: summarise(list(seeds.values())) for row, seeds in rows.items()}))
    if args.out is None:
        print(text)
    else:
        write_text_atomic(args.out, text)


if __name__ == "__main__":
    main()
