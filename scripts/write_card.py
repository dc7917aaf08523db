"""Write the card of a shipped perception weights file: weights/NAME.card.json and weights/NAME.md.

The card says how the file was made (the generate and train commands, the config, the steps, the wall
time and the CPU), its sha256, its figures on the training dataset's val split and on a small check
dataset that `tests/test_shipped_weights.py` regenerates (both image precisions):

    .venv/bin/python scripts/write_card.py --weights weights/NAME.pt --run RUN --generate "simscenes generate ..." \
        --train "vip3d train ..." --cpu "..." --val VAL.json --check-generate "--scenes 8 --seed 12 --preset small" \
        --check-bf16 CHECK_BF16.json --check-fp32 CHECK_FP32.json [--note TEXT]
"""
from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from vip3d.safe_load import safe_torch_load
from vip3d.weights import file_sha256


def table(fig: dict) -> str:
    """Markdown rows of one figures dict (perception_card.py's)."""
    rows = ["| range | class | AP@2m | AP@4m | mAP (0.5-4 m) | ATE [m] | AOE [rad] |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for band, label in (("full", "full (50 m / 40 m)"), ("within_30m", "within 30 m")):
        for cls, f in fig[band].items():
            rows.append(f"| {label} | {cls} | {f['AP@2m']:.3f} | {f['AP@4m']:.3f} | {f['mAP']:.3f} | {f['ATE']:.3f} | "
                        f"{f['AOE']:.3f} |")
    return "\n".join(rows)


def main() -> None:
    """Write both files."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", required=True, type=Path)
    p.add_argument("--run", required=True, type=Path, help="the run directory (checkpoint.pt, metrics.jsonl)")
    p.add_argument("--generate", required=True)
    p.add_argument("--train", required=True)
    p.add_argument("--cpu", required=True)
    p.add_argument("--val", required=True, type=Path)
    p.add_argument("--check-generate", required=True)
    p.add_argument("--check-bf16", required=True, type=Path)
    p.add_argument("--check-fp32", required=True, type=Path)
    p.add_argument("--note", default="")
    a = p.parse_args()
    ckpt = safe_torch_load(a.run / "checkpoint.pt")
    name = a.weights.name
    card = {
        "weights": name, "sha256": file_sha256(a.weights), "size_bytes": a.weights.stat().st_size,
        "generate": a.generate, "train": a.train, "config": ckpt["config"], "steps": ckpt["step"],
        "train_seconds": round(ckpt.get("elapsed_s", 0.0)), "cpu": a.cpu,
        "val": json.loads(a.val.read_text()),
        "check": {"generate": shlex.split(a.check_generate), "split": "all",
                  "figures": {"bfloat16": json.loads(a.check_bf16.read_text()),
                              "float32": json.loads(a.check_fp32.read_text())}},
        "note": a.note,
    }
    base = a.weights.with_suffix("")
    Path(f"{base}.card.json").write_text(json.dumps(card, indent=1) + "\n")
    head = ckpt["config"]["model"]["head"]
    md = f"""# {name}

Perception weights for `vip3d train --init weights/{name}`: backbone, FPN, image head and DETR3D head
of `cpu-small` ({"with" if head["cue_head"] else "without"} the cue-attribute head; keypoint sampling
{"on" if head["keypoints"] else "off"}), trained as a single-frame detector (`--stage perception`: no
tracking, no trajectories). {a.note}

- sha256 `{card["sha256"]}` ({card["size_bytes"] / 2**20:.1f} MiB; `weights/SHA256SUMS`, checked on load)
- data: `{a.generate}`
- training: `{a.train}`
- {card["steps"]} steps of 3 frames, {card["train_seconds"] / 3600:.2f} h of wall time on {a.cpu}
- config: `{name.replace(".pt", ".card.json")}` holds every field

## Figures on the val split of its dataset (image convolutions in {card["val"]["precision"]})

{table(card["val"])}

## Reproduction check

`simscenes generate --out DIR {a.check_generate}` (deterministic), all its scenes; the slow test
`tests/test_shipped_weights.py` regenerates it and expects these AP to 1e-3.

bfloat16 (a CPU with AMX / AVX512-BF16):

{table(card["check"]["figures"]["bfloat16"])}

float32 (every other CPU):

{table(card["check"]["figures"]["float32"])}
"""
    Path(f"{base}.md").write_text(md)
    print(f"wrote {base}.card.json and {base}.md")


if __name__ == "__main__":
    main()
