"""Plot a run's training loss (500-step means) and validation loss from its metrics.jsonl.

    python benchmarks/plot_loss.py RUN/metrics.jsonl docs/pictures/loss_curve.png
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main(metrics: str, out: str, window: int = 500) -> None:
    rows = [json.loads(line) for line in open(metrics) if line.strip()]
    steps = np.array([r["step"] for r in rows if "loss" in r])
    loss = np.array([r["loss"] for r in rows if "loss" in r])
    val = [(r["step"], r["val_loss"]) for r in rows if "val_loss" in r]
    ends = np.arange(window, steps.max() + 1, window)
    means = [loss[(steps > e - window) & (steps <= e)].mean() for e in ends]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, loss, color="0.8", lw=0.5, label="training loss per step")
    ax.plot(ends - window / 2, means, "o-", label=f"training loss, {window}-step mean")
    if val:
        ax.plot(*zip(*val), "s-", label="validation loss")
    ax.set_xlabel("step")
    ax.set_ylabel("total loss per clip")
    ax.set_ylim(0, np.percentile(loss, 99.5))
    ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print("500-step means:", ", ".join(f"{m:.1f}" for m in means))
    print("validation:", ", ".join(f"{s}: {v:.1f}" for s, v in val))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
