"""AP at 2 m against training steps (log scale) from perception_card.py figures of a run's snapshots.

Each input is a JSON written by ``benchmarks/perception_card.py --json``, named ``step<N>.json``; the
plot shows vehicle AP over the full range and within 30 m and pedestrian AP, the issue's floors as
dashed lines, and for each curve the step where a least-squares line (AP against log steps) would
reach its floor.

    .venv/bin/python benchmarks/plot_ap_curve.py OUT.png step400.json step800.json ... [--title T]
"""
from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

#: (label, band, class, floor) of each curve
CURVES = (("vehicle, 50 m", "full", "vehicle", 0.55), ("vehicle, 30 m", "within_30m", "vehicle", 0.75),
          ("pedestrian, 40 m", "full", "pedestrian", 0.6))


def crossing(steps: list[int], ap: list[float], floor: float) -> float | None:
    """The step where a least-squares line of AP against log steps, through every point but the first
    (still in warm-up), reaches ``floor`` (None: not rising). Within one cosine schedule the last points
    flatten as the rate decays, so this is a rough guide to a longer schedule, not a forecast."""
    x, y = [math.log(s) for s in steps[1:]], ap[1:]
    if len(x) < 2:
        return None
    mx, my = sum(x) / len(x), sum(y) / len(y)
    slope = sum((a - mx) * (b - my) for a, b in zip(x, y)) / sum((a - mx) ** 2 for a in x)
    if slope <= 0:
        return None
    return float(steps[-1]) if ap[-1] >= floor else math.exp(mx + (floor - my) / slope)


def main() -> None:
    """Draw the curves and print the table and the crossings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("figures", type=Path, nargs="+")
    parser.add_argument("--title", default="perception stage: AP at 2 m (val)")
    args = parser.parse_args()
    rows = sorted((int(re.search(r"step(\d+)", p.name).group(1)), json.loads(p.read_text())) for p in args.figures)
    steps = [s for s, _ in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, band, cls, floor in CURVES:
        ap = [f[band][cls]["AP@2m"] for _, f in rows]
        line, = ax.plot(steps, ap, "o-", label=label)
        ax.axhline(floor, ls="--", color=line.get_color(), lw=0.8)
        cross = crossing(steps, ap, floor)
        print(f"{label:17s} " + " ".join(f"{s}:{a:.3f}" for s, a in zip(steps, ap)) +
              f"  floor {floor}: " + ("not rising" if cross is None else f"reached near step {cross:.0f}"))
    ax.set_xscale("log")
    ax.set_xlabel("training steps (3 frames each)")
    ax.set_ylabel("AP at 2 m")
    ax.set_ylim(0, 1)
    ax.set_title(args.title)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)


if __name__ == "__main__":
    main()
