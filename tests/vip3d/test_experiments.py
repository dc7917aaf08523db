"""`vip3d experiments` on cpu-tiny and the fake dataset: the grid runs, tables come out, reruns resume."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.experiments import summarise  # noqa: E402


def test_summarise_mean_and_std_over_seeds():
    def cell(epa):
        return {"status": "done", "all": {"mean": {"EPA": epa, "minADE": 1.0, "minFDE": 2.0, "MR": 0.5,
                                                   "AMOTA": 0.1, "mAP": 0.2}}}
    s = summarise([cell(0.1), cell(0.3), {"status": "failed", "reason": "boom"}])
    assert s["n"] == 2 and s["failed"] == ["boom"]
    assert s["all"]["EPA"]["mean"] == pytest.approx(0.2)
    assert s["all"]["EPA"]["std"] == pytest.approx(0.1414213562)  # sample std of 0.1, 0.3
    assert s["ambiguous"]["EPA"]["mean"] is None


def test_tiny_grid_runs_and_resumes(tmp_path, capsys):
    from vip3d.cli import main

    a = make_fake_nuscenes(tmp_path / "cues")
    b = make_fake_nuscenes(tmp_path / "hidden")
    out = tmp_path / "results"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(a), "--data-hidden", str(b), "--out", str(out),
            "--seeds", "0", "1", "--eval-future-steps", "2", "--no-progress"]
    assert main(args) == 0
    first = capsys.readouterr().out
    report = json.loads((out / "experiments.json").read_text())
    rows = report["rows"]
    for row in ("vip3d", "traditional-kf", "traditional-centerpoint", "vip3d@hidden", "vip3d-egocentric",
                "traditional-goal", "traditional-heatmap", "traditional-egocentric"):
        assert rows[row]["n"] == 2, row
    # the eval cells hold real evaluations: 10 vehicles / 4 pedestrians with a full 2-step horizon
    cell = next(c for k, c in report["cells"].items() if k == "eval/vip3d-cues-s0")
    assert cell["all"]["per_class"]["vehicle"]["counts"]["num_gt"] == 10
    assert cell["ambiguous"]["meta"]["subset"] == "ambiguous"
    tables = (out / "tables.md").read_text()
    for title in ("Table 1", "Table 2", "Table 3", "Table 4", "Cue ablation: all agents", "ambiguous from motion"):
        assert title in tables
    assert "(2) |" in tables  # mean ± std (2 seeds)
    assert "[experiments] model/allocentric-regression-cues-s0 ..." in first
    # a rerun finds every finished cell and recomputes nothing (cells that failed are tried again)
    assert main(args) == 0
    second = capsys.readouterr().out
    rerun = {line.split()[1] for line in second.splitlines()
             if line.startswith("[experiments]") and line.endswith("...")}
    failed = {k for k, c in report["cells"].items() if c["status"] == "failed"}
    assert rerun <= failed
    assert "eval/vip3d-cues-s0" not in rerun and "model/allocentric-regression-cues-s0" not in rerun
    # a cell whose done marker is gone is resumed from its checkpoint
    model_dir = Path(report["cells"]["model/allocentric-regression-cues-s0"]["dir"])
    (model_dir / "done.json").unlink()
    assert main(args) == 0
    third = capsys.readouterr().out
    assert "[experiments] model/allocentric-regression-cues-s0 ..." in third
    assert "[experiments] eval/vip3d-cues-s0" not in third  # its evaluations depend on the same cell directory
    # a later checkout holds the finished cells' records but not their files: a cell still to run that
    # needs a missing checkpoint fails naming it, the finished cells keep their results
    import shutil
    s1 = report["cells"]["model/allocentric-regression-cues-s1"]
    Path(s1["checkpoint"]).unlink()
    shutil.rmtree(report["cells"]["eval/vip3d-cues-s1"]["dir"])
    assert main(args) == 0
    capsys.readouterr()
    later = json.loads((out / "experiments.json").read_text())
    cell = later["cells"]["eval/vip3d-cues-s1"]
    assert cell["status"] == "failed" and s1["checkpoint"] in cell["reason"]
    assert later["rows"]["vip3d"]["n"] == 1 and later["rows"]["traditional-kf"]["n"] == 2
    assert later["cells"]["model/allocentric-regression-cues-s1"]["status"] == "done"


def test_bad_thread_count_is_a_user_error(tmp_path, capsys):
    from vip3d.cli import main

    data = make_fake_nuscenes(tmp_path / "cues")
    assert main(["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(tmp_path / "r"),
                 "--threads", "0"]) == 2
    assert "--threads must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
