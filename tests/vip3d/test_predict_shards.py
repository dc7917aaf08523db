"""`vip3d predict --shard I/N` in parts and `vip3d eval --results PART...`: the same metrics as one run."""
import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """3 scenes (val: 2), a tiny untrained model reporting every query, one whole predict run."""
    from vip3d.config import CPU_TINY, to_dict
    from vip3d.model import build_model

    tmp = tmp_path_factory.mktemp("shards")
    root = make_fake_nuscenes(tmp / "ds", num_scenes=3)
    cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=replace(CPU_TINY.model.track_rules, birth_score=0.0,
                                                                           miss_score=0.0)))
    torch.manual_seed(0)
    torch.save({"model": build_model(cfg.model).state_dict(), "config": to_dict(cfg)}, tmp / "ckpt.pt")
    base = ["predict", "--checkpoint", str(tmp / "ckpt.pt"), "--data", str(root), "--no-progress"]
    assert main(base + ["--out", str(tmp / "whole.json")]) == 0
    for i in range(2):
        assert main(base + ["--out", str(tmp / f"part{i}.json"), "--shard", f"{i}/2"]) == 0
    return root, tmp


def _metrics(capsys, root: Path, out: Path, *results: Path) -> dict:
    assert main(["eval", "--data", str(root), "--out", str(out), "--no-progress", "--future-steps", "2",
                 "--results", *map(str, results)]) == 0
    capsys.readouterr()
    metrics = json.loads(out.read_text())
    metrics.pop("time_s")
    metrics["meta"].pop("results_file")
    return metrics


def test_parts_hold_one_scene_each_and_score_as_the_whole_run(run, capsys):
    root, tmp = run
    parts = [json.loads((tmp / f"part{i}.json").read_text()) for i in range(2)]
    whole = json.loads((tmp / "whole.json").read_text())
    assert [p["meta"]["shard"]["scenes"] for p in parts] == [["scene-0001"], ["scene-0002"]]
    assert len(whole["results"]) == 12  # 2 val scenes of 6 samples, split between the parts
    assert sorted([*parts[0]["results"], *parts[1]["results"]]) == sorted(whole["results"])
    merged = _metrics(capsys, root, tmp / "m-parts.json", tmp / "part1.json", tmp / "part0.json")
    single = _metrics(capsys, root, tmp / "m-whole.json", tmp / "whole.json")
    assert merged == single
    assert single["per_class"]["vehicle"]["counts"]["num_gt"] > 0  # something was scored


@pytest.mark.parametrize("case, message", [("overlap", "both shard 0/2"), ("missing", "1/2 missing"),
                                           ("whole", "a whole results file")])
def test_mismatched_parts_are_one_line(run, capsys, case, message):
    root, tmp = run
    parts = {"overlap": ["part0", "part0"], "missing": ["part0"], "whole": ["part0", "whole"]}[case]
    rc = main(["eval", "--data", str(root), "--no-progress", "--results", *(str(tmp / f"{p}.json") for p in parts)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and message in err
