"""`vip3d experiments` on cpu-tiny and the fake dataset: the grid runs, tables come out, reruns resume."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # fake_nuscenes
from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.evaluate import METRICS_VERSION  # noqa: E402
from vip3d.experiments.tables import (epa_decomposition, eval_rows, expected_outcomes, format_tables,  # noqa: E402
                                      outcomes_table, paired_rows, summarise)


def test_summarise_mean_and_std_over_seeds():
    def cell(epa):
        return {"status": "done", "all": {"mean": {"EPA": epa, "minADE": 1.0, "minFDE": 2.0, "MR": 0.5,
                                                   "AMOTA": 0.1, "mAP": 0.2}}}
    s = summarise([cell(0.1), cell(0.3), {"status": "failed", "reason": "boom"}])
    assert s["n"] == 2 and s["failed"] == ["boom"]
    assert s["all"]["EPA"]["mean"] == pytest.approx(0.2)
    assert s["all"]["EPA"]["std"] == pytest.approx(0.1414213562)  # sample std of 0.1, 0.3
    assert s["ambiguous"]["EPA"]["mean"] is None


def test_epa_decomposition_multiplies_back_to_epa():
    # vehicles: 20 GT with a full future (25 in all), 10 of them matched, 4 of those hit, 5 false positives
    counts = {"num_gt": 20, "num_gt_all": 25, "num_hit": 4, "num_fp": 5, "fde_count": 10}
    metrics = {"meta": {"config": {"epa": {"fp_penalty": 0.5}}},
               "per_class": {"vehicle": {"EPA": 4 / 20 - 0.5 * 5 / 25, "counts": counts},
                             "pedestrian": {"EPA": None, "counts": {**counts, "num_gt": 0, "fde_count": 0}}}}
    d = epa_decomposition(metrics)
    assert (d["vehicle match"], d["vehicle hit"], d["vehicle FP penalty"]) == pytest.approx((0.5, 0.4, 0.1))
    assert d["vehicle match"] * d["vehicle hit"] - d["vehicle FP penalty"] == pytest.approx(d["vehicle EPA"])
    assert d["pedestrian match"] is None and d["pedestrian hit"] is None  # no GT with a full future
    s = summarise([{"status": "done", "all": {"mean": {"EPA": 0.1}, **metrics}}])
    assert s["all"]["vehicle hit"]["mean"] == pytest.approx(0.4) and s["all"]["pedestrian hit"]["n"] == 0


def test_epa_decomposition_by_range_band_and_its_table():
    near = {"num_gt": 8, "num_gt_all": 10, "num_hit": 3, "num_fp": 2, "fde_count": 6}
    empty = {"num_gt": 0, "num_gt_all": 0, "num_hit": 0, "num_fp": 0, "fde_count": 0}
    by_range = {"0-20": {"EPA": 3 / 8 - 0.5 * 2 / 10, "counts": near}, "20-30": {"EPA": None, "counts": empty},
                "30-50": {"EPA": None, "counts": {**empty, "num_fp": 4}}, "0-30": {"EPA": 0.275, "counts": near}}
    metrics = {"meta": {"config": {"epa": {"fp_penalty": 0.5}}},
               "per_class": {"vehicle": {"EPA": 0.1, "counts": near, "by_range": by_range},
                             "pedestrian": {"EPA": None, "counts": empty}}}
    d = epa_decomposition(metrics)
    assert (d["vehicle match 0-20"], d["vehicle hit 0-20"], d["vehicle FP penalty 0-20"]) == pytest.approx((0.75, 0.5, 0.1))
    assert d["vehicle EPA 0-20"] == pytest.approx(0.275) and d["vehicle match 20-30"] is None
    assert d["vehicle FP penalty 30+"] is None  # four FPs but no GT agent there: undefined, not infinite
    assert "pedestrian match 0-20" not in d  # an output without by_range has no band entries
    s = summarise([{"status": "done", "all": {"mean": {"EPA": 0.1}, **metrics}}])
    assert s["all"]["vehicle match 0-20"]["mean"] == pytest.approx(0.75)
    md = format_tables({"vip3d": s}, {"preset": "p", "seeds": [0], "eval_future_steps": 12, "cells": {}})
    row = next(line for line in md.splitlines() if line.startswith("| ViP3D | 0-20 |"))
    assert "0.750 ± 0.000 (1)" in row and "0.275 ± 0.000 (1)" in row


def test_hit_by_how_far_the_agent_moves_is_summarised_over_seeds_and_tabled():
    """by_motion's match and hit per band, mean over seeds; a band without matched agents (hit None in
    the JSON) is left out of its mean, not counted as 0."""
    def result(hit_moving):
        band = {"match": 0.5, "hit": hit_moving, "minFDE": 3.0, "counts": {}}
        still = {"match": 1.0, "hit": 1.0, "minFDE": 0.2, "counts": {}}
        per_class = {"vehicle": {"EPA": 0.1, "counts": {"num_gt": 4, "num_gt_all": 4, "num_hit": 2, "num_fp": 0,
                                                        "fde_count": 3},
                                 "by_motion": {"0-1": still, "1-4": {**band, "hit": None}, "4-10": band,
                                               "10+": band}}}
        return {"status": "done", "all": {"mean": {"EPA": 0.1}, "per_class": per_class,
                                          "meta": {"config": {"epa": {"fp_penalty": 0.5}}}}}
    s = summarise([result(0.25), result(0.75)])
    assert s["all"]["vehicle hit moved 4-10"]["mean"] == pytest.approx(0.5)
    assert s["all"]["vehicle hit moved 4-10"]["n"] == 2 and s["all"]["vehicle hit moved 1-4"]["n"] == 0
    assert s["all"]["vehicle match moved 0-1"]["mean"] == 1.0
    md = format_tables({"vip3d": s}, {"preset": "p", "seeds": [0, 1], "eval_future_steps": 12, "cells": {}})
    lines = md.splitlines()
    head = lines.index(next(line for line in lines if line.startswith("### Where the trajectories miss")))
    assert lines[head + 2].startswith("| pipeline | vehicle hit moved 0-1 | vehicle hit moved 1-4 |")
    row = next(line for line in lines[head:] if line.startswith("| ViP3D: agent queries |"))
    assert row.split(" | ")[1:4] == ["1.000 ± 0.000 (2)", "–", "0.500 ± 0.354 (2)"]


def test_expected_outcomes_are_paired_within_seeds():
    def cell(all_epa, amb_epa=None):
        out = {"status": "done", "all": {"mean": {"EPA": all_epa}}}
        if amb_epa is not None:
            out["ambiguous"] = {"mean": {"EPA": amb_epa}}
        return out
    rows = {  # row -> seed -> eval cell
        "vip3d": {0: cell(0.20, 0.30), 1: cell(0.22, 0.30), 2: cell(0.24, 0.30)},
        "traditional-kf": {0: cell(0.10, 0.10), 1: cell(0.11, 0.12), 2: cell(0.12, 0.14)},
        "vip3d@hidden": {0: cell(0.15, 0.30), 1: cell(0.15, 0.30), 2: cell(0.15)},
        "traditional-kf@hidden": {0: cell(0.10, 0.30), 1: cell(0.10, 0.10), 2: {"status": "failed"}},
    }
    got = {(o["traditional"], o["outcome"]): o for o in expected_outcomes(rows)}
    gap = got["Kalman filter", "1. ViP3D - traditional, all agents"]
    assert gap["per_seed"] == pytest.approx({0: 0.10, 1: 0.11, 2: 0.12})
    assert gap["mean"] == pytest.approx(0.11) and gap["std"] == pytest.approx(0.01)
    assert gap["spread"] == pytest.approx(0.02)  # ViP3D's EPA varies more over seeds than the gap does
    assert gap["holds"] is True
    amb = got["Kalman filter", "2. gap on ambiguous agents - gap on all"]  # gaps 0.20, 0.18, 0.16 minus the above
    assert amb["per_seed"] == pytest.approx({0: 0.10, 1: 0.07, 2: 0.04})
    assert amb["std"] == pytest.approx(0.03) and amb["spread"] == pytest.approx(0.03) and amb["holds"] is True
    # seed 2's hidden traditional cell failed: only seeds 0 and 1 pair up; hidden gaps 0.05, 0.05
    hid = got["Kalman filter", "3. gap with cues shown - hidden, all agents"]
    assert hid["per_seed"] == pytest.approx({0: 0.05, 1: 0.06}) and hid["holds"] is True
    assert hid["spread"] == pytest.approx(2 ** 0.5 / 100)  # the std of ViP3D's EPA over seeds 0, 1 (0.20, 0.22)
    hid_amb = got["Kalman filter", "3. gap with cues shown - hidden, ambiguous agents"]
    assert hid_amb["per_seed"] == pytest.approx({0: 0.20, 1: -0.02})
    assert hid_amb["std"] == pytest.approx(0.1555635) and hid_amb["holds"] is False  # mean 0.09 < its spread
    assert got["Kalman filter", "2. gap on cued agents - gap on all"]["holds"] is None  # no cell has that subset
    none = got["CenterPoint", "1. ViP3D - traditional, all agents"]
    assert none["per_seed"] == {} and none["mean"] is None and none["holds"] is None
    one = expected_outcomes({"vip3d": {0: cell(0.3)}, "traditional-kf": {0: cell(0.1)}})[0]
    assert one["mean"] == pytest.approx(0.2) and one["holds"] is None  # one seed cannot tell
    table = outcomes_table(expected_outcomes(rows))
    assert ("| 1. ViP3D - traditional, all agents | Kalman filter | s0 +0.100, s1 +0.110, s2 +0.120 | "
            "+0.110 ± 0.010 | 0.020 | yes |") in table
    assert "| 1. ViP3D - traditional, all agents | CenterPoint | – | – | – | cannot tell |" in table


def _eval_cell(folder: Path, label: str, data: str, seed: int, epa: float, fingerprint: dict) -> None:
    cell_dir = folder / "cells" / f"eval-{label}-{data}-s{seed}-0123456789"
    cell_dir.mkdir(parents=True)
    spec = {"method": label, "data": fingerprint}
    (cell_dir / "cell.json").write_text(json.dumps({"kind": "eval", "name": f"{label}-{data}-s{seed}", "spec": spec}))
    (cell_dir / "done.json").write_text(json.dumps({"status": "done", "all": {"mean": {"EPA": epa}}}))


def test_paired_rows_take_vip3d_from_one_folder_and_the_traditional_pipelines_from_another(tmp_path):
    shown, hidden = {"root": "/d/small", "hide_cues": False}, {"root": "/d/small_hidden", "hide_cues": True}
    vip, trad = tmp_path / "vip", tmp_path / "trad"
    for seed, (v, vh, t, th) in enumerate(((0.30, 0.20, 0.10, 0.08), (0.32, 0.21, 0.12, 0.09))):
        _eval_cell(vip, "vip3d", "cues", seed, v, shown)
        _eval_cell(vip, "vip3d", "hidden", seed, vh, hidden)
        _eval_cell(trad, "traditional-kf", "cues", seed, t, shown)
        _eval_cell(trad, "traditional-kf", "hidden", seed, th, hidden)
        _eval_cell(trad, "vip3d", "cues", seed, 0.0, {"root": "/d/elsewhere"})  # the other folder's ViP3D: not taken
        _eval_cell(trad, "traditional-centerpoint-goal", "cues", seed, t / 2, shown)  # Table 3's row "traditional-goal"
    (vip / "cells" / "eval-vip3d-cues-s5-unfinished").mkdir()  # no done.json: skipped
    rows = paired_rows(vip, trad)
    assert sorted(rows) == ["traditional-goal", "traditional-kf", "traditional-kf@hidden", "vip3d", "vip3d@hidden"]
    got = {(o["traditional"], o["outcome"]): o for o in expected_outcomes(rows)}
    assert got["Kalman filter", "1. ViP3D - traditional, all agents"]["per_seed"] == pytest.approx({0: 0.20, 1: 0.20})
    cue = got["Kalman filter", "3. gap with cues shown - hidden, all agents"]  # (v - t) - (vh - th)
    assert cue["per_seed"] == pytest.approx({0: 0.08, 1: 0.08})
    script = Path(__file__).resolve().parents[3] / "scripts" / "paired_outcomes.py"
    out = tmp_path / "paired.md"
    subprocess.run([sys.executable, str(script), "--vip3d", str(vip), "--traditional", str(trad), "--out", str(out)],
                   check=True)
    text = out.read_text()
    assert "| vip3d@hidden | all | 0.200 | 0.210 |" in text
    assert "| 3. gap with cues shown - hidden, all agents | Kalman filter | s0 +0.080, s1 +0.080 | +0.080 ± 0.000 |" in text
    # Table 1 over the two seeds: ViP3D (0.30, 0.32) and the Kalman filter (0.10, 0.12), the grid's own rows
    assert "| ViP3D (queries) | – | – | – | – | 0.310 ± 0.014 (2) | – | – |" in text
    assert "| Traditional (detector -> Kalman filter -> predictor) | – | – | – | – | 0.110 ± 0.014 (2) | – | – |" in text
    assert "| Goal (TNT): traditional | – | – | – | – | 0.055 ± 0.007 (2) |" in text
    _eval_cell(trad, "traditional-centerpoint", "cues", 0, 0.1, {"root": "/d/other", "hide_cues": False})
    with pytest.raises(ValueError, match="row traditional-centerpoint was scored on another 'cues' dataset"):
        paired_rows(vip, trad)
    _eval_cell(trad, "traditional-kf", "cues", 7, 0.1, {"root": "/d/other", "hide_cues": False})
    with pytest.raises(ValueError, match="another 'cues' dataset than the other seeds of row traditional-kf"):
        eval_rows(trad)
    (trad / "cells" / "eval-traditional-kf-cues-s7-0123456789" / "done.json").write_text("{broken")
    with pytest.raises(ValueError, match="eval-traditional-kf-cues-s7-0123456789: not an eval cell's record"):
        eval_rows(trad)
    with pytest.raises(FileNotFoundError, match="no cells/ folder"):
        eval_rows(tmp_path / "nowhere")


def test_tiny_grid_runs_and_resumes(tmp_path, capsys, monkeypatch):
    import vip3d.baselines.pipelines as pipelines
    from vip3d.cli import main

    detected = []  # the traditional pipelines' detector runs, one per frame
    real = pipelines.detect
    monkeypatch.setattr(pipelines, "detect", lambda *a, **k: detected.append(1) or real(*a, **k))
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
    for title in ("Table 1", "Table 2", "Table 3", "Table 4", "Cue ablation: all agents", "ambiguous from motion",
                  "ambiguous agents that show a cue", "Expected outcomes", "Where EPA comes from"):
        assert title in tables
    assert "(2) |" in tables  # mean ± std (2 seeds)
    gap = report["outcomes"][0]
    assert set(gap["per_seed"]) == {"0", "1"}  # the tiny grid's two seeds, paired
    epa = [report["cells"][f"eval/{r}-cues-s0"]["all"]["mean"]["EPA"] for r in ("vip3d", "traditional-kf")]
    assert gap["per_seed"]["0"] == pytest.approx(epa[0] - epa[1])
    assert "[experiments] model/allocentric-regression-cues-s0 ..." in first
    # each default model's detector ran once per val frame (6) for its 5 (cues) / 2 (hidden) traditional evaluations
    assert len(detected) == 2 * 2 * 6
    # a model's readers run right after it, before the next model trains (checkpoints stay on the machine)
    started = [line.split()[1] for line in first.splitlines() if line.startswith("[experiments]") and line.endswith("...")]
    for seed in (0, 1):
        readers = [i for i, k in enumerate(started) if k.endswith(f"-cues-s{seed}")
                   and k.startswith(("eval/traditional", "predictor/tracks", "eval/trajectories"))]
        others = [i for i, k in enumerate(started) if k.startswith("model/") and k.endswith(f"-cues-s{seed}")
                  and k != f"model/allocentric-regression-cues-s{seed}"]
        # the traditional pipelines' 5 evaluations and the Table 2 predictors (the 2-step model tracks nothing)
        assert len(readers) >= 7 and len(others) == 3 and max(readers) < min(others)
    # a rerun finds every finished cell and recomputes nothing (cells that failed are tried again)
    assert main(args) == 0
    second = capsys.readouterr().out
    rerun = {line.split()[1] for line in second.splitlines()
             if line.startswith("[experiments]") and line.endswith("...")}
    failed = {k for k, c in report["cells"].items() if c["status"] == "failed"}
    assert rerun <= failed
    assert "eval/vip3d-cues-s0" not in rerun and "model/allocentric-regression-cues-s0" not in rerun
    # a run of one seed adds to the tables already in --out instead of replacing them
    one = list(args)
    one[one.index("--seeds") + 1:one.index("--seeds") + 3] = ["1"]
    assert main(one) == 0
    capsys.readouterr()
    gathered = json.loads((out / "experiments.json").read_text())
    assert gathered["seeds"] == [0, 1] and gathered["run_seeds"] == [1]
    assert gathered["rows"]["vip3d"]["n"] == 2 and set(gathered["outcomes"][0]["per_seed"]) == {"0", "1"}
    assert gathered["rows"]["vip3d"] == report["rows"]["vip3d"]
    # a file there that is not a report: said so, and the tables are written anew over this run's seeds
    (out / "experiments.json").write_text("{")
    assert main(one) == 0
    assert "experiments.json: not an experiments report" in capsys.readouterr().out
    assert json.loads((out / "experiments.json").read_text())["rows"]["vip3d"]["n"] == 1
    assert main(args) == 0
    capsys.readouterr()
    # a cell finished before the cued subset existed gets it from its results file, without predicting again
    done = Path(cell["dir"]) / "done.json"
    record = json.loads(done.read_text())
    cued = record.pop("cued")
    assert cued["meta"]["subset"] == "cued"
    done.write_text(json.dumps(record))
    assert main(args) == 0
    assert "[experiments] eval/vip3d-cues-s0 ..." not in capsys.readouterr().out
    def scores(metrics):  # without the evaluation's timings
        return {k: v for k, v in metrics.items() if k != "time_s"}
    assert scores(json.loads(done.read_text())["cued"]) == scores(cued)
    assert scores(json.loads((Path(cell["dir"]) / "metrics.json").read_text())["cued"]) == scores(cued)
    # one scored by an older evaluator (no metrics_version, no by_motion) is scored again the same way
    record = json.loads(done.read_text())
    del record["all"]["meta"]["metrics_version"], record["all"]["per_class"]["vehicle"]["by_motion"]
    done.write_text(json.dumps(record))
    assert main(args) == 0
    assert "[experiments] eval/vip3d-cues-s0 ..." not in capsys.readouterr().out
    again = json.loads(done.read_text())["all"]
    assert again["meta"]["metrics_version"] == METRICS_VERSION and "by_motion" in again["per_class"]["vehicle"]
    assert scores(again) == scores(json.loads((Path(cell["dir"]) / "metrics.json").read_text())["all"])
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
    # a dry run says so before anything runs, and writes nothing
    before = sorted(p.name for p in (out / "cells").iterdir()), (out / "experiments.json").read_bytes()
    assert main(args + ["--dry-run"]) == 0
    plan = capsys.readouterr().out
    assert f"blocked  eval/vip3d-cues-s1: needs {s1['checkpoint']}" in plan
    assert "to run   eval/vip3d-cues-s1" not in plan and "eval/vip3d-cues-s0" not in plan
    assert plan.splitlines()[0].startswith(f"{sum(c['status'] == 'done' for c in report['cells'].values()) - 1} done, ")
    assert (sorted(p.name for p in (out / "cells").iterdir()), (out / "experiments.json").read_bytes()) == before
    assert main(args) == 0
    capsys.readouterr()
    later = json.loads((out / "experiments.json").read_text())
    cell = later["cells"]["eval/vip3d-cues-s1"]
    assert cell["status"] == "failed" and s1["checkpoint"] in cell["reason"]
    assert later["rows"]["vip3d"]["n"] == 1 and later["rows"]["traditional-kf"]["n"] == 2
    assert later["cells"]["model/allocentric-regression-cues-s1"]["status"] == "done"
    # the reason lists that cell and every cell computed from it, seed 1's and no other
    stale = cell["reason"].split("rm -r ")[1].split()
    cells = report["cells"]
    # seed 1's cells on the cues data that read that model: the traditional pipelines on its detector (Tables 1,
    # 3, 4) and Table 2 on its tracks; not the GT-trained predictors, nor the other models and their evaluations
    s1_cells = {k: c["dir"] for k, c in cells.items()
                if k.endswith("-cues-s1") and c.get("dir") and Path(c["dir"]).is_dir()}
    reads = {"eval/traditional", "predictor/tracks", "eval/trajectories"}
    used = {d for k, d in s1_cells.items() if any(k.startswith(r) for r in reads)}
    used.add(s1_cells["model/allocentric-regression-cues-s1"])
    assert s1_cells["eval/traditional-kf-cues-s1"] in used and set(stale) == used
    assert not any("-s0-" in d or "hidden" in d for d in stale) and all(Path(d).is_dir() for d in stale)
    # doing what it says recomputes them, and the rows have both seeds again
    for d in stale:
        shutil.rmtree(d)
    assert main(args) == 0
    redone = {line.split()[1] for line in capsys.readouterr().out.splitlines()
              if line.startswith("[experiments]") and line.endswith("...")}
    assert {"model/allocentric-regression-cues-s1", "eval/traditional-kf-cues-s1"} <= redone
    assert "eval/vip3d-cues-s0" not in redone
    final = json.loads((out / "experiments.json").read_text())
    assert final["rows"]["vip3d"]["n"] == 2 and final["cells"]["eval/vip3d-cues-s1"]["status"] == "done"


def test_bad_thread_count_is_a_user_error(tmp_path, capsys):
    from vip3d.cli import main

    data = make_fake_nuscenes(tmp_path / "cues")
    assert main(["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(tmp_path / "r"),
                 "--threads", "0"]) == 2
    assert "--threads must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_dry_run_plan_lists_every_cell_of_the_grid_once(tmp_path, capsys):
    """The plan's counts add up to the whole grid: a cell that reads one left out by --only is not run
    either, and is counted so (one seed with both datasets: 21 cells on the cues data, 5 on the hidden)."""
    from vip3d.cli import main

    args = ["experiments", "--preset", "cpu-tiny", "--data", str(make_fake_nuscenes(tmp_path / "cues")),
            "--data-hidden", str(make_fake_nuscenes(tmp_path / "hidden")), "--out", str(tmp_path / "r"),
            "--seeds", "0", "--no-progress", "--dry-run"]
    assert main(args) == 0
    assert capsys.readouterr().out.splitlines()[0] == "0 done, 26 to run, 0 blocked, 0 not run " \
                                                      "(filtered out by --only, computed by another process, " \
                                                      "or reading a cell that is)"
    assert main(args + ["--only", "model/allocentric-goal", "eval/vip3d-hidden"]) == 0
    plan = capsys.readouterr().out.splitlines()
    # the hidden ViP3D evaluation reads the hidden model, which --only leaves out: neither runs
    assert plan[0].startswith("0 done, 1 to run, 0 blocked, 25 not run ")
    assert plan[1:] == ["  to run   model/allocentric-goal-cues-s0"]
    assert not (tmp_path / "r").exists()


def test_max_steps_is_part_of_a_model_cell_and_bounds_its_training(tmp_path, capsys):
    from vip3d.cli import main

    data = make_fake_nuscenes(tmp_path / "cues")
    out = tmp_path / "r"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
            "--only", "model/allocentric-regression-cues", "--no-progress"]
    assert main(args + ["--max-steps", "3"]) == 0
    report = json.loads((out / "experiments.json").read_text())
    cell = report["cells"]["model/allocentric-regression-cues-s0"]
    assert cell["steps"] == 3 and report["max_steps"] == 3
    assert json.loads((Path(cell["dir"]) / "cell.json").read_text())["spec"]["max_steps"] == 3
    assert main(args) == 0  # the preset's 2 steps: another cell, trained anew
    capsys.readouterr()
    default = json.loads((out / "experiments.json").read_text())["cells"]["model/allocentric-regression-cues-s0"]
    assert default["steps"] == 2 and default["dir"] != cell["dir"]
    assert main(args + ["--max-steps", "0"]) == 2
    assert "--max-steps must be >= 1" in capsys.readouterr().err


def test_frame_heading_sets_the_traditional_pipelines_frames(tmp_path, capsys):
    """`vip3d experiments --frame-heading motion`: the traditional pipelines predict in frames along
    each track's motion (their eval cells' spec and results say so); ViP3D's own cell is unchanged,
    and a grid without the flag (test_tiny_grid_runs_and_resumes) keeps its specs."""
    from vip3d.cli import main

    data = make_fake_nuscenes(tmp_path / "cues")
    out = tmp_path / "r"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
            "--max-steps", "1", "--no-progress", "--only", "model/allocentric-regression-cues",
            "predictor/gt-allocentric-regression-cues", "eval/traditional-kf-cues", "eval/vip3d-cues"]
    assert main(args + ["--frame-heading", "motion"]) == 0
    capsys.readouterr()
    report = json.loads((out / "experiments.json").read_text())
    kf, vip = report["cells"]["eval/traditional-kf-cues-s0"], report["cells"]["eval/vip3d-cues-s0"]
    assert kf["status"] == vip["status"] == "done" and report["frame_heading"] == "motion"
    spec = lambda c: json.loads((Path(c["dir"]) / "cell.json").read_text())["spec"]
    meta = lambda c: json.loads((Path(c["dir"]) / "results.json").read_text())["meta"]
    assert spec(kf)["frame_heading"] == "motion" and meta(kf)["frame_heading"] == "motion"
    assert "frame_heading" not in spec(vip) and "frame_heading" not in meta(vip)
    # without the flag: the same model and ViP3D cell, the Kalman filter pipeline another cell
    assert main(args) == 0
    capsys.readouterr()
    cells = json.loads((out / "experiments.json").read_text())["cells"]
    assert cells["eval/vip3d-cues-s0"]["dir"] == vip["dir"]
    assert cells["eval/traditional-kf-cues-s0"]["dir"] != kf["dir"]
    assert "frame_heading" not in spec(cells["eval/traditional-kf-cues-s0"])


def test_config_file_trains_other_model_cells(tmp_path, capsys):
    """`vip3d experiments --config FILE`: every ViP3D model of the grid gets the file's fields (in
    its spec, so another cell than the preset's), the checkpoint holds them, experiments.json
    records them; a bad file fails before any cell runs, naming the file."""
    import torch

    from vip3d.cli import main

    data = make_fake_nuscenes(tmp_path / "cues")
    out = tmp_path / "r"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
            "--max-steps", "1", "--no-progress", "--only", "model/allocentric-regression-cues"]
    assert main(args) == 0
    plain = json.loads((out / "experiments.json").read_text())["cells"]["model/allocentric-regression-cues-s0"]
    cfg = tmp_path / "mi.json"
    cfg.write_text(json.dumps({"model": {"prediction": {"motion_input_frames": 2}}}))
    assert main(args + ["--config", str(cfg)]) == 0
    capsys.readouterr()
    report = json.loads((out / "experiments.json").read_text())
    cell = report["cells"]["model/allocentric-regression-cues-s0"]
    assert cell["status"] == plain["status"] == "done" and cell["dir"] != plain["dir"]
    spec = json.loads((Path(cell["dir"]) / "cell.json").read_text())["spec"]
    assert spec["config"]["model"]["prediction"]["motion_input_frames"] == 2
    assert report["config"]["changed"]["model"]["prediction"]["motion_input_frames"] == 2
    ckpt = torch.load(Path(cell["checkpoint"]), map_location="cpu", weights_only=False)
    assert ckpt["config"]["model"]["prediction"]["motion_input_frames"] == 2
    assert any(k.startswith("motion_embed.") for k in ckpt["model"])

    cfg.write_text('{"model": {"prediction": {"motion_input_frames": -1}}}')
    assert main(args + ["--config", str(cfg)]) == 2
    assert "mi.json" in capsys.readouterr().err
    cfg.write_text("{not json")
    assert main(args + ["--config", str(cfg)]) == 2
    assert "mi.json" in capsys.readouterr().err


def test_both_table2_predictors_learn_from_one_run_over_the_train_split(tmp_path, capsys, monkeypatch):
    """The two Table 2 predictors read the same tracks: ViP3D runs over the train split once (with
    its queries), the trajectories-only predictor gets that batch without them."""
    import vip3d.baselines.pipelines as pipelines
    from vip3d.baselines.predictor import load_predictor
    from vip3d.cli import main

    runs = []
    real = pipelines.tracked_training_batch
    monkeypatch.setattr(pipelines, "tracked_training_batch",
                        lambda *a, **k: runs.append((a[5].query_dim, a[6])) or real(*a, **k))
    data = make_fake_nuscenes(tmp_path / "cues")
    cfg = tmp_path / "born.json"  # every query born, so the 1-step model reports tracks
    cfg.write_text(json.dumps({"model": {"track_rules": {"birth_score": 0.0, "miss_score": 0.0}}}))
    out = tmp_path / "r"
    assert main(["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
                 "--max-steps", "1", "--no-progress", "--config", str(cfg),
                 "--only", "model/allocentric-regression-cues", "predictor/tracks"]) == 0
    capsys.readouterr()
    cells = json.loads((out / "experiments.json").read_text())["cells"]
    tracks, queries = cells["predictor/tracks-cues-s0"], cells["predictor/tracks+queries-cues-s0"]
    assert tracks["status"] == queries["status"] == "done"
    assert runs == [(32, True)]
    assert [load_predictor(c["predictor"]).cfg.query_dim for c in (tracks, queries)] == [0, 32]


def hold_lock(path: Path) -> subprocess.Popen:
    """Another process that holds the cell lock at ``path`` (an exclusive flock, its pid written) until killed."""
    code = ("import fcntl, os, sys, time\n"
            "fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\n"
            "os.write(fd, str(os.getpid()).encode())\n"
            "print('held', flush=True)\n"
            "time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_reproduce_lost_retrains_a_lost_checkpoint_and_keeps_its_readers_only_if_it_repeats(tmp_path, capsys):
    """A checkout on another machine has a finished model's record but not its checkpoint: with
    --reproduce-lost the model is retrained aside and its file put back when the retrain has the same
    weights (or, for a record from before the digest, the same steps and last loss), so the cell that
    needed it runs; a retrain that differs leaves the record alone and blocks the reader, saying why,
    unless no finished cell read the lost file: then the retrain replaces the cell."""
    import shutil

    from vip3d.cli import main
    from vip3d.experiments.cell_lock import LOCK
    from vip3d.experiments.lost import weights_sha256

    out = tmp_path / "r"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(make_fake_nuscenes(tmp_path / "cues")),
            "--out", str(out), "--seeds", "0", "--no-progress", "--only", "model/allocentric-regression-cues-s0",
            "eval/vip3d-cues-s0", "predictor/gt-allocentric-regression-cues-s0", "eval/traditional-kf-cues-s0"]
    assert main(args) == 0
    capsys.readouterr()
    cells = json.loads((out / "experiments.json").read_text())["cells"]
    model, reader = cells["model/allocentric-regression-cues-s0"], cells["eval/vip3d-cues-s0"]
    other = cells["eval/traditional-kf-cues-s0"]  # a finished reader of the model that stays finished
    assert other["status"] == "done"
    ckpt, done = Path(model["checkpoint"]), Path(model["dir"]) / "done.json"
    assert model["threads"] == 1 and model["weights_sha256"] == weights_sha256(ckpt)

    def lose(record: dict) -> None:  # the checkout of another machine: records, no files; the reader to run
        ckpt.unlink()
        shutil.rmtree(reader["dir"])
        done.write_text(json.dumps(record))

    # a record from before the digest: the retrain must repeat its steps and last loss
    old = {k: v for k, v in model.items() if k not in ("threads", "weights_sha256")}
    lose(old)
    assert main(args + ["--dry-run"]) == 0
    assert f"blocked  eval/vip3d-cues-s0: needs {ckpt}" in capsys.readouterr().out
    assert main(args + ["--dry-run", "--reproduce-lost"]) == 0
    plan = capsys.readouterr().out
    assert f"to run   eval/vip3d-cues-s0 (after retraining {model['dir']} to put back {ckpt})" in plan
    assert not ckpt.exists()
    # while another live process retrains it (its lock in the model's dir), this run leaves it
    holder = hold_lock(Path(model["dir"]) / LOCK)
    try:
        assert main(args + ["--reproduce-lost"]) == 0
        log = capsys.readouterr().out
        assert "retraining it" not in log and not ckpt.exists()
        left = json.loads((out / "experiments.json").read_text())["cells"]["eval/vip3d-cues-s0"]
        assert left["status"] == "not-run" and f"(pid {holder.pid}) is computing {model['dir']}" in left["reason"]
    finally:
        holder.kill()
        holder.wait()
    assert main(args + ["--reproduce-lost"]) == 0  # its holder gone: the lock is taken over
    log = capsys.readouterr().out
    assert "model/allocentric-regression-cues-s0: retrained in" in log and "the same steps, last_loss" in log
    assert "[experiments] model/allocentric-regression-cues-s0 ..." not in log  # its cell is not recomputed
    back = json.loads(done.read_text())
    assert weights_sha256(ckpt) == model["weights_sha256"] == back["weights_sha256"]
    assert back["reproduced"]["checked"] == ["steps", "last_loss"] and back["seconds"] == model["seconds"]
    assert not (Path(model["dir"]) / "reproduce").exists()
    redone = json.loads((out / "experiments.json").read_text())["cells"]["eval/vip3d-cues-s0"]
    assert redone["status"] == "done" and redone["all"]["mean"] == reader["all"]["mean"]

    # a retrain that does not repeat the record (another digest): the record stays, the reader is blocked
    tampered = {**back, "weights_sha256": "0" * 64}
    lose(tampered)
    assert main(args + ["--reproduce-lost"]) == 0
    capsys.readouterr()
    blocked = json.loads((out / "experiments.json").read_text())["cells"]["eval/vip3d-cues-s0"]
    assert blocked["status"] == "failed"
    assert f"weights_sha256 {model['weights_sha256']!r} instead of {'0' * 64!r}" in blocked["reason"]
    assert "another draw" in blocked["reason"]
    assert json.loads(done.read_text()) == tampered and not ckpt.exists()
    assert (Path(model["dir"]) / "reproduce" / ckpt.name).is_file()  # the retrain is kept for a look
    # the recipe it gives removes the readers of the old draw, not the model (its retrain stays)
    recipe = blocked["reason"].split("rm -r ")[1]
    assert recipe.endswith("then run again with --reproduce-lost")
    assert recipe.split(",")[0].split() == [other["dir"]]

    # with no finished reader left (the other evaluation gone too, as the recipe says), there is nothing
    # to stay consistent with: the retrain (here the one kept above, resumed at its last step) becomes the cell
    shutil.rmtree(other["dir"])
    assert main(args + ["--reproduce-lost"]) == 0
    assert "no finished cell read the lost one, so this one replaces it" in capsys.readouterr().out
    now = json.loads(done.read_text())
    assert now["weights_sha256"] == weights_sha256(ckpt) == model["weights_sha256"]
    assert now["replaced"]["weights_sha256"] == "0" * 64 and now["checkpoint"] == str(ckpt)
    assert not (Path(model["dir"]) / "reproduce").exists()
    final = json.loads((out / "experiments.json").read_text())["cells"]
    assert final["eval/vip3d-cues-s0"]["status"] == final["eval/traditional-kf-cues-s0"]["status"] == "done"


def test_a_cell_another_live_process_computes_is_left_to_it_and_a_dead_ones_lock_is_taken_over(tmp_path, capsys):
    """Two `vip3d experiments` over one --out (two seeds side by side, or a rerun started while the
    first still runs) must not compute the same cell at once: a cell whose running.pid names a live
    process is left to it (not run, saying who), a lock whose process is gone is taken over."""
    import signal

    from vip3d.cli import main
    from vip3d.experiments.cell_lock import LOCK

    out = tmp_path / "r"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(make_fake_nuscenes(tmp_path / "cues")),
            "--out", str(out), "--seeds", "0", "--no-progress", "--only", "predictor/gt-allocentric-regression-cues-s0"]
    assert main(args) == 0
    capsys.readouterr()
    key = "predictor/gt-allocentric-regression-cues-s0"
    first = json.loads((out / "experiments.json").read_text())["cells"][key]
    cell = Path(first["dir"])
    assert first["status"] == "done" and not (cell / LOCK).exists()  # released when done

    (cell / "done.json").unlink()
    # a file that names a live pid but is not locked (a dead run's pid reused) holds nothing
    (cell / LOCK).write_text(str(os.getppid()))
    assert main(args + ["--dry-run"]) == 0
    assert "0 done, 1 to run" in capsys.readouterr().out
    other = hold_lock(cell / LOCK)  # a live process that holds the cell
    try:
        assert main(args) == 0
        log = capsys.readouterr().out
        left = json.loads((out / "experiments.json").read_text())["cells"][key]
        assert left["status"] == "not-run" and f"pid {other.pid}" in left["reason"]
        assert f"[experiments] {key} not run: another process (pid {other.pid})" in log
        assert not (cell / "done.json").exists() and (cell / LOCK).read_text() == str(other.pid)
        assert main(args + ["--dry-run"]) == 0  # the plan counts it as not run, not as to run
        plan = capsys.readouterr().out
        assert "0 to run, 0 blocked" in plan and f"{key} not run: another process (pid {other.pid})" in plan
    finally:
        other.send_signal(signal.SIGKILL)
        other.wait()
    # its holder is gone (a killed run): the next run takes the lock over and computes the cell
    assert main(args) == 0
    assert f"[experiments] {key} ..." in capsys.readouterr().out
    again = json.loads((cell / "done.json").read_text())
    assert again["status"] == "done" and again["final_loss"] == first["final_loss"]
    assert not (cell / LOCK).exists()


def test_init_starts_every_model_from_perception_weights_and_is_part_of_its_cell(tmp_path, capsys):
    """--init FILE: the model cell's spec holds the file's sha256, its run starts from it (init.json);
    cpu-tiny has no shipped weights, so its default ('shipped') trains from scratch, as before."""
    from vip3d.cli import main
    from vip3d.weights import file_sha256

    data = make_fake_nuscenes(tmp_path / "cues")
    out = tmp_path / "r"
    assert main(["train", "--data", str(data), "--preset", "cpu-tiny", "--stage", "perception",
                 "--out", str(tmp_path / "perc"), "--max-steps", "1"]) == 0
    weights = tmp_path / "perc" / "checkpoint.pt"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
            "--only", "model/allocentric-regression-cues", "--no-progress", "--max-steps", "1"]
    assert main(args) == 0
    scratch = json.loads((out / "experiments.json").read_text())["cells"]["model/allocentric-regression-cues-s0"]
    assert "init" not in json.loads((Path(scratch["dir"]) / "cell.json").read_text())["spec"]
    assert not (Path(scratch["dir"]) / "init.json").exists()
    assert main(args + ["--init", str(weights)]) == 0
    cell = json.loads((out / "experiments.json").read_text())["cells"]["model/allocentric-regression-cues-s0"]
    assert cell["dir"] != scratch["dir"]
    assert json.loads((Path(cell["dir"]) / "cell.json").read_text())["spec"]["init"] == file_sha256(weights)
    assert json.loads((Path(cell["dir"]) / "init.json").read_text())["sha256"] == file_sha256(weights)
    capsys.readouterr()
    assert main(args + ["--init", str(tmp_path / "missing.pt")]) == 2
    assert "perception weights not found" in capsys.readouterr().err


def test_a_dataset_without_a_val_split_is_refused_before_any_cell(tmp_path, capsys):
    from vip3d.cli import main

    data = make_fake_nuscenes(tmp_path / "one", num_scenes=1, num_samples=3)
    assert main(["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(tmp_path / "r"),
                 "--seeds", "0", "--no-progress"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d experiments: error: {data}: split 'val' has no samples (0 of its 1 scene(s) are in it), nothing "
        "to evaluate the grid on; choose another --split, or generate 2 or more scenes so that val gets one"]
    assert not (tmp_path / "r" / "cells").exists()


def test_tables_name_how_many_agents_each_figure_averages():
    """minADE counts every matched agent with a future step, minADE_full / minFDE / MR only those with a
    full future, EPA the GT agents with a full future: classes summed, mean over seeds."""
    from vip3d.experiments.tables import _cell

    def cell(ade_count, fde_count):
        rest = {"num_gt_all": 9, "num_hit": 1, "num_fp": 0}
        per_class = {"vehicle": {"EPA": 0.1, "counts": {"ade_count": ade_count, "fde_count": fde_count, "num_gt": 9,
                                                        **rest}},
                     "pedestrian": {"EPA": 0.1, "counts": {"ade_count": 4, "fde_count": 3, "num_gt": 5, **rest}}}
        return {"status": "done", "all": {"mean": {"EPA": 0.1, "minADE": 1.0, "minADE_full": 1.5, "minFDE": 2.0,
                                                   "MR": 0.5}, "per_class": per_class,
                                          "meta": {"config": {"epa": {"fp_penalty": 0.5}}}}}
    s = summarise([cell(10, 8), cell(12, 8)])
    assert [s["all"][m]["agents"] for m in ("minADE", "minADE_full", "minFDE", "MR", "EPA")] == [15, 11, 11, 11, 14]
    assert _cell(s, "minADE") == "1.00 ± 0.00 (2; 15 agents)" and _cell(s, "EPA") == "0.100 ± 0.000 (2; 14 agents)"
    assert _cell(s, "AMOTA") == "–"  # no population, no AMOTA in these cells


def test_a_grid_from_perception_weights_fine_tunes_a_detector_for_the_traditional_pipelines(tmp_path, capsys):
    """With --init, the traditional pipelines read their own detector cell (the same weights fine-tuned
    as a single-frame detector for the same steps), not the default ViP3D model, and the two
    fine-tuning rows appear: the no-cue start (its spec holds --init-no-cues' sha256) and the cue loss
    kept on; a grid from scratch has neither (its plan: test_dry_run_plan_lists_every_cell_of_the_grid_once)."""
    from vip3d.checkpoint import load_checkpoint
    from vip3d.cli import main
    from vip3d.config import Stage
    from vip3d.weights import file_sha256

    data = make_fake_nuscenes(tmp_path / "cues")
    for seed, run in enumerate(("perc", "perc-no-cues")):
        assert main(["train", "--data", str(data), "--preset", "cpu-tiny", "--stage", "perception", "--seed",
                     str(seed), "--out", str(tmp_path / run), "--max-steps", "1", "--no-progress"]) == 0
    weights, no_cues = tmp_path / "perc" / "checkpoint.pt", tmp_path / "perc-no-cues" / "checkpoint.pt"
    assert file_sha256(weights) != file_sha256(no_cues)
    out = tmp_path / "r"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
            "--no-progress", "--max-steps", "1", "--eval-future-steps", "2", "--init", str(weights),
            "--init-no-cues", str(no_cues)]
    capsys.readouterr()
    assert main(args + ["--dry-run"]) == 0
    plan = capsys.readouterr().out
    # weights whose head has no keypoints: the lamp-window row cannot run, said in the plan
    assert "model/allocentric-regression+lamp-window-cues-s0" in plan and "samples keypoints" in plan
    for cell in ("detector/cues-s0", "model/allocentric-regression+no-cue-init-cues-s0",
                 "model/allocentric-regression+cue-loss-cues-s0", "eval/vip3d-no-cue-init-cues-s0",
                 "predictor/gt-allocentric-regression+cues-cues-s0", "eval/traditional-kf+cues-cues-s0"):
        assert f"to run   {cell}" in plan, cell
    assert main(args + ["--only", "detector/", "eval/traditional-kf-cues", "predictor/gt-allocentric-regression-cues",
                        "model/allocentric-regression+no-cue-init"]) == 0
    report = json.loads((out / "experiments.json").read_text())
    detector = report["cells"]["detector/cues-s0"]
    _, cfg = load_checkpoint(detector["checkpoint"])
    assert cfg.train.stage is Stage.PERCEPTION and detector["steps"] == 1
    assert json.loads((Path(detector["dir"]) / "init.json").read_text())["sha256"] == file_sha256(weights)
    kf = json.loads((Path(report["cells"]["eval/traditional-kf-cues-s0"]["dir"]) / "cell.json").read_text())
    assert kf["spec"]["model"] == detector["dir"]
    no_cue = Path(report["cells"]["model/allocentric-regression+no-cue-init-cues-s0"]["dir"])
    assert json.loads((no_cue / "cell.json").read_text())["spec"]["init"] == file_sha256(no_cues)
    tables = (out / "tables.md").read_text()
    assert "equal compute from the same start" in tables.lower() and f"(sha256 {file_sha256(weights)[:12]})" in tables


def test_feature_cache_freezes_every_fine_tuned_backbone_in_cells_of_their_own(tmp_path, capsys):
    """--feature-cache DIR: the model and detector cells say frozen_backbone (other cells than the full
    fine-tuning's), their backbone and FPN leave training as --init's weights while the rest moves, the
    features lie in DIR (one folder for both: the same weights, the same images); without --init it is
    one line, exit 2."""
    import torch

    from vip3d.checkpoint import load_checkpoint
    from vip3d.cli import main
    from vip3d.weights import read_weights

    data = make_fake_nuscenes(tmp_path / "cues")
    assert main(["train", "--data", str(data), "--preset", "cpu-tiny", "--stage", "perception",
                 "--out", str(tmp_path / "perc"), "--max-steps", "1", "--no-progress"]) == 0
    weights = tmp_path / "perc" / "checkpoint.pt"
    out, cache = tmp_path / "r", tmp_path / "features"
    args = ["experiments", "--preset", "cpu-tiny", "--data", str(data), "--out", str(out), "--seeds", "0",
            "--no-progress", "--max-steps", "2", "--init", str(weights), "--init-no-cues", "none",
            "--only", "model/allocentric-regression-cues", "detector/"]
    assert main(args) == 0
    full = json.loads((out / "experiments.json").read_text())["cells"]
    assert main(args + ["--feature-cache", str(cache)]) == 0
    report = json.loads((out / "experiments.json").read_text())
    assert report["frozen_backbone"] is True
    start = read_weights(weights)[0]
    for key in ("model/allocentric-regression-cues-s0", "detector/cues-s0"):
        cell = report["cells"][key]
        assert cell["dir"] != full[key]["dir"], key
        assert json.loads((Path(cell["dir"]) / "cell.json").read_text())["spec"]["frozen_backbone"] is True
        assert "frozen_backbone" not in json.loads((Path(full[key]["dir"]) / "cell.json").read_text())["spec"]
        trained = load_checkpoint(cell["checkpoint"])[0].state_dict()
        frozen = [k for k in trained if k.startswith(("backbone.", "fpn."))]
        assert frozen and all(torch.equal(trained[k], start[k]) for k in frozen), key
        moved = [k for k in trained if k.startswith("head.") and k in start and not torch.equal(trained[k], start[k])]
        assert moved, key  # the DETR3D head still trains
    assert len(list(cache.glob("*/cache.json"))) == 1 and list(cache.glob("*/*/*.pt"))
    capsys.readouterr()
    assert main(args + ["--init", "none", "--feature-cache", str(cache)]) == 2
    assert "--feature-cache freezes the backbone and FPN" in capsys.readouterr().err


def test_the_tables_name_weights_under_the_working_directory_by_a_relative_path(tmp_path, monkeypatch):
    """The shipped weights read `weights/...` in a committed tables.md, not one machine's checkout path;
    a file elsewhere keeps the path it was given."""
    from vip3d.experiments.grid import shown_path

    (tmp_path / "repo" / "weights").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "repo")
    assert shown_path(tmp_path / "repo" / "weights" / "w.pt") == "weights/w.pt"
    assert shown_path(Path("weights/w.pt")) == "weights/w.pt"
    assert shown_path(tmp_path / "elsewhere.pt") == str(tmp_path / "elsewhere.pt")


def test_wall_time_by_kind_sums_finished_cells_and_a_resumed_trainings_whole_run():
    from vip3d.experiments.tables import wall_time_by_kind

    cells = {"model/a-cues-s0": {"status": "done", "seconds": 600.0, "train_seconds": 7200.0},  # resumed: its whole run
             "model/b-cues-s0": {"status": "done", "seconds": 3600.0},
             "model/c-cues-s0": {"status": "failed", "seconds": 99.0},
             "eval/vip3d-cues-s0": {"status": "done", "seconds": 180.0}}
    assert wall_time_by_kind(cells) == {"model": {"cells": 2, "hours": 3.0}, "eval": {"cells": 1, "hours": 0.05}}
