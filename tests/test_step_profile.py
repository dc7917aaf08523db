"""benchmarks/step_profile.py on cpu-tiny: the parts' times add up to the step's wall time and their
FLOPs to FlopCounterMode's total, and every part the issue names has a row."""
import runpy
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests" / "vip3d"))  # fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402


def test_profile_parts_add_up_to_the_step(tmp_path, monkeypatch, capsys):
    torch.set_num_threads(1)
    root = make_fake_nuscenes(tmp_path / "ds")
    monkeypatch.setattr(sys, "argv", ["step_profile.py", "--data", str(root), "--preset", "cpu-tiny", "--steps", "2"])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(REPO / "benchmarks" / "step_profile.py"), run_name="__main__")
    assert done.value.code == 0
    lines = capsys.readouterr().out.splitlines()
    names = ("backbone", "FPN", "image head", "DETR3D sampling", "DETR3D decoder", "tracker", "map encoder",
             "agent-map attention", "trajectory decoder", "matching", "loss", "glue")

    def row(name: str) -> list[str]:
        return next(line[len(name):].split() for line in lines if line.startswith(name + " "))

    parts = [row(p) for p in names]
    assert all(len(r) == 6 for r in parts)  # fwd ms, bwd ms, share, GFLOP, GFLOP/s, of peak
    total = row("sum of parts")
    # GFLOP per part sum to the counted total (to the printed rounding), and backbone + FPN dominate
    assert sum(float(r[3]) for r in parts) == pytest.approx(float(total[3]), abs=0.01 * len(parts))
    assert float(row("backbone")[3]) + float(row("FPN")[3]) > 0.5 * float(total[3])
    # forward + backward of the parts plus the optimiser is the step's wall time (medians: within 25%)
    wall = float(next(line for line in lines if line.startswith("training step (wall)")).split()[3])
    summed = (float(total[0]) + float(total[1]) + float(row("optimiser (AdamW, clip)")[0])) / 1e3
    assert summed == pytest.approx(wall, rel=0.25)
