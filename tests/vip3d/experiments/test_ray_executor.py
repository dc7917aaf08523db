"""`vip3d experiments --executor ray`: a two-cell grid (a model and the evaluation that reads it) as
Ray tasks gives the records of the sequential grid."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # fake_nuscenes
from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.cli import main  # noqa: E402

TIMINGS = {"seconds", "train_seconds", "seconds_per_frame"}  # and every "*_s": timings differ run to run


def _records(out: Path) -> dict[str, dict]:
    """The grid's done.json records by cell key, without timings and with ``out`` as ``<out>``."""
    def clean(obj):
        if isinstance(obj, dict):
            return {k: clean(v) for k, v in obj.items() if k not in TIMINGS and not k.endswith("_s")}
        if isinstance(obj, str):
            return obj.replace(str(out), "<out>")
        return obj
    cells = json.loads((out / "experiments.json").read_text())["cells"]
    done = {k: json.loads((Path(c["dir"]) / "done.json").read_text()) for k, c in cells.items()
            if c.get("status") == "done"}
    # the evaluation's directory hashes its model's directory, which names ``out``
    return {k: {**clean(r), "dir": None, "predict": {**clean(r["predict"]), "out": None}} if k.startswith("eval/")
            else clean(r) for k, r in done.items()}


@pytest.mark.slow  # about 30 s: Ray's workers import torch and vip3d
def test_two_cell_grid_under_ray_gives_the_sequential_records(tmp_path, capsys, ray_local):
    data = make_fake_nuscenes(tmp_path / "cues")
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--seeds", "0", "--eval-future-steps", "2",
            "--only", "model/allocentric-regression-cues", "eval/vip3d-cues", "--no-progress", "--init", "none"]
    assert main(args + ["--out", str(tmp_path / "seq")]) == 0
    assert main(args + ["--out", str(tmp_path / "ray"), "--executor", "ray"]) == 0
    seq, ray = _records(tmp_path / "seq"), _records(tmp_path / "ray")
    assert sorted(seq) == ["eval/vip3d-cues-s0", "model/allocentric-regression-cues-s0"]
    assert ray == seq  # the same weights (their sha256), steps, losses and metrics
    assert not list((tmp_path / "ray" / "cells").glob("*/running.pid"))  # every lock released
    capsys.readouterr()


def test_executor_ray_without_ray_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as when it is not installed
    data = make_fake_nuscenes(tmp_path / "cues")
    rc = main(["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(tmp_path / "r"),
               "--executor", "ray", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "pip install .[distributed]" in err
    assert not (tmp_path / "r").exists()
