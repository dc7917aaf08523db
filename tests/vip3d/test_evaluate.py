"""`vip3d eval` on the fake dataset with results built from its ground truth (answers worked out by hand).

Val split = scene 1, 6 samples; with a 2-step horizon samples 0..3 are scored for prediction. GT agents
with a full 2-step future there: vehicles 10 (car_ahead 4, parked 4, truck_late 1 at sample 1, car_gap 1
at sample 3), pedestrians 4. The fake cue records mark samples 0 and 1 as ambiguous (5 vehicles, 2 peds).
"""
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fake_nuscenes import cut_velocity_neighbours, make_fake_nuscenes  # noqa: E402

from vip3d.cli import main  # noqa: E402
from vip3d.data.ground_truth import GroundTruth  # noqa: E402
from vip3d.errors import UserError  # noqa: E402
from vip3d.evaluate import EvalConfig, evaluate, format_markdown  # noqa: E402
from vip3d.metrics.results_file import ResultsFile, SamplePredictions, load_results, save_results  # noqa: E402

T = 2


@pytest.fixture(scope="module")
def gt(tmp_path_factory):
    return GroundTruth(make_fake_nuscenes(tmp_path_factory.mktemp("ds")), future_steps=T)


def results_from_gt(gt, final_offset=None, extra_fp=False, ped_id_switch_at=None, ped_box=None) -> ResultsFile:
    """Perfect predictions (1 mode = the GT future), then the requested perturbations
    (``ped_box``: (size factor, yaw offset [rad], velocity offset [m/s]) of every pedestrian box)."""
    samples = {}
    for k, token in enumerate(gt.sample_tokens("val")):
        agents = gt.agents(token)
        rows = []
        for a in agents:
            fut = np.where(a.future_valid[:, None], a.future_xy, a.translation[:2])  # (T, 2)
            if final_offset and a.instance_token.endswith("car_ahead"):
                fut = fut.copy()
                fut[-1, 1] += final_offset
            tid = a.instance_token
            if ped_id_switch_at is not None and tid.endswith("ped") and k >= ped_id_switch_at:
                tid = "new_ped_track"
            size, rotation, velocity = a.size_wlh, a.rotation, a.velocity[:2]
            if ped_box is not None and a.label == 1:
                yaw = a.yaw + ped_box[1]
                size, rotation = size * ped_box[0], np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
                velocity = velocity + ped_box[2]
            rows.append((a.translation, size, rotation, a.label, tid, fut[None], velocity))
        if extra_fp:
            ego = gt.reader.sample(token).T_global_ego[:3, 3]
            rows.append((ego + [0.0, 30.0, 0.0], np.ones(3), np.array([1.0, 0, 0, 0]), 0, f"fp{k}",
                         np.tile(ego[:2], (1, gt.future_steps, 1)), np.zeros(2)))
        n = len(rows)
        ids = np.empty(n, dtype=object)
        ids[:] = [r[4] for r in rows]
        samples[token] = SamplePredictions(
            np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
            np.array([r[6] for r in rows]), np.array([r[3] for r in rows]), np.ones(n), ids, np.ones(n),
            np.stack([r[5] for r in rows]), np.ones((n, 1)))
    return ResultsFile({"method": "gt"}, samples)


CFG = EvalConfig(future_steps=T)


def test_perfect_results(gt):
    m = evaluate(results_from_gt(gt), gt, "val", CFG)
    assert m["meta"]["num_samples"] == 6 and m["meta"]["num_samples_prediction"] == 4
    assert m["per_class"]["vehicle"]["counts"]["num_gt"] == 10
    assert m["per_class"]["pedestrian"]["counts"]["num_gt"] == 4
    for c in ("vehicle", "pedestrian"):
        r = m["per_class"][c]
        assert (r["EPA"], r["minADE"], r["minFDE"], r["MR"]) == (1.0, 0.0, 0.0, 0.0)
        assert r["AMOTA"] == pytest.approx(1.0) and r["AMOTP"] == pytest.approx(0.0) and r["IDS"] == 0
        assert r["mAP"] == pytest.approx(1.0)
    assert m["mean"]["EPA"] == 1.0 and m["mean"]["IDS"] == 0.0
    for c in ("vehicle", "pedestrian"):
        assert [m["per_class"][c][k] for k in ("ATE", "ASE", "AOE", "AVE")] == pytest.approx([0.0] * 4, abs=1e-9)


def test_true_positive_errors(gt):
    # every pedestrian box twice the size, turned 2 rad and 0.6 / 0.8 m/s off: the errors are the same
    # for every match, so every point of the curve reads them
    m = evaluate(results_from_gt(gt, ped_box=(2.0, 2.0, np.array([0.6, 0.8]))), gt, "val", CFG)
    ped, veh = m["per_class"]["pedestrian"], m["per_class"]["vehicle"]
    assert (ped["ATE"], ped["ASE"], ped["AOE"], ped["AVE"]) == pytest.approx((0.0, 1 - 1 / 8, 2.0, 1.0))
    assert (veh["ATE"], veh["ASE"], veh["AOE"], veh["AVE"]) == pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-9)
    assert m["mean"]["AOE"] == pytest.approx(1.0) and m["mean"]["ASE"] == pytest.approx(0.875 / 2)
    assert ped["mAP"] == pytest.approx(1.0)  # AP looks at centres only
    assert "| AOE [rad] ↓ | 0.000 | 2.000 | 1.000 |" in format_markdown(m)


def test_unknown_gt_velocity_is_left_out_of_ave(tmp_path):
    # truck_late's lone box (sample 1 of val) has no velocity (NaN, as the devkit's box_velocity): whatever
    # is predicted for it, AVE reads only the boxes whose velocity is known
    root = make_fake_nuscenes(tmp_path / "ds")
    cut_velocity_neighbours(root)
    gt_cut = GroundTruth(root, future_steps=T)
    truck = next(a for a in gt_cut.agents("sample_1_1") if a.instance_token == "inst_1_truck_late")
    assert np.isnan(truck.velocity).all()
    results = results_from_gt(gt_cut)
    preds = results.samples["sample_1_1"]
    ids = list(preds.tracking_ids)
    row = ids.index("inst_1_truck_late")
    preds.velocity[:] = np.nan_to_num(preds.velocity)
    preds.velocity[row] = [5.0, 0.0]
    for k, p in enumerate(results.samples.values()):  # distinct scores: AVE reads the running mean
        p.scores[:] = 0.5 - 0.01 * k - 0.001 * np.arange(len(p))
    preds.scores[row], preds.scores[ids.index("inst_1_car_ahead")] = 0.99, 0.98  # ranked first
    veh = evaluate(results, gt_cut, "val", CFG)["per_class"]["vehicle"]
    assert veh["AVE"] == pytest.approx(0.0, abs=1e-9) and veh["ATE"] == pytest.approx(0.0, abs=1e-9)
    preds.velocity[ids.index("inst_1_car_ahead")] += [0.0, 3.0]  # a known one 3 m/s off does count
    assert evaluate(results, gt_cut, "val", CFG)["per_class"]["vehicle"]["AVE"] > 0.1


def test_false_positives_and_misses(gt):
    m = evaluate(results_from_gt(gt, extra_fp=True), gt, "val", CFG)
    assert m["per_class"]["vehicle"]["counts"]["num_fp"] == 4
    assert m["per_class"]["vehicle"]["EPA"] == pytest.approx((10 - 0.5 * 4) / 10)
    assert m["mean"]["EPA"] == pytest.approx((0.8 + 1.0) / 2)
    m = evaluate(results_from_gt(gt, final_offset=3.0), gt, "val", CFG)
    v = m["per_class"]["vehicle"]
    assert v["EPA"] == pytest.approx(6 / 10)  # car_ahead misses in all 4 scored samples
    assert v["MR"] == pytest.approx(4 / 10)
    assert v["minFDE"] == pytest.approx(4 * 3.0 / 10)
    # 13 matched vehicles with a valid step (truck_late at sample 3 has none); car_ahead ADE (0 + 3) / 2
    assert v["minADE"] == pytest.approx(4 * 1.5 / 13)
    assert v["minADE_full"] == pytest.approx(4 * 1.5 / 10)  # minFDE's 10 agents with a full future
    md = format_markdown(m)
    assert "| minADE [m] ↓ | 0.46 (13) | 0.00 (4) | 0.23 |" in md
    assert "| minADE (full) [m] ↓ | 0.60 (10) | 0.00 (4) | 0.30 |" in md and "| MR ↓ | 0.400 (10) |" in md
    assert v["mAP"] == pytest.approx(1.0)  # boxes untouched
    bands = v["by_range"]  # every band's counts sum to the class's; "0-30" is the first two together
    assert list(bands) == ["0-20", "20-30", "30-50", "0-30"]
    for k in ("num_gt", "num_hit", "num_fp", "fde_count", "num_gt_all"):
        assert sum(bands[b]["counts"][k] for b in ("0-20", "20-30", "30-50")) == v["counts"][k]
        assert bands["0-30"]["counts"][k] == bands["0-20"]["counts"][k] + bands["20-30"]["counts"][k]
    assert "EPA by range from the ego [m]" in md
    moved = v["by_motion"]  # every GT agent with a full future in one motion band; no band has a false positive
    assert list(moved) == ["0-1", "1-4", "4-10", "10+"]
    for k in ("num_gt", "num_hit", "fde_count"):
        assert sum(b["counts"][k] for b in moved.values()) == v["counts"][k]
    assert all(b["counts"]["num_fp"] == 0 for b in moved.values())
    assert sum(b["counts"]["num_gt"] - b["counts"]["num_hit"] for b in moved.values()) == 4  # car_ahead's misses
    assert "Hit by how far the GT agent moves over the horizon [m]" in md


def test_ambiguous_subset(gt):
    m = evaluate(results_from_gt(gt, extra_fp=True), gt, "val", EvalConfig(future_steps=T, subset="ambiguous"))
    v = m["per_class"]["vehicle"]["counts"]
    assert (v["num_gt"], v["num_gt_all"], v["num_hit"], v["num_fp"]) == (5, 10, 5, 4)
    assert m["per_class"]["vehicle"]["EPA"] == pytest.approx(1 - 0.5 * 4 / 10)
    assert m["meta"]["subset"] == "ambiguous"


def test_cued_subset(gt):
    # ambiguous at samples 0 and 1; of those, car_ahead shows its left signal and the pedestrian its
    # head yaw: 2 cued vehicles (both car_ahead), 2 cued pedestrians
    cued = [a.instance_token for tok in gt.sample_tokens("val") for a in gt.agents(tok) if a.cued]
    assert len(cued) == 4
    assert sum(t.endswith("car_ahead") for t in cued) == 2 and sum(t.endswith("ped") for t in cued) == 2
    # car_ahead's final position 3 m off: on cued vehicles no hit, where 3 of the 5 ambiguous ones hit
    res = results_from_gt(gt, final_offset=3.0, extra_fp=True)
    m = evaluate(res, gt, "val", EvalConfig(future_steps=T, subset="cued"))
    v = m["per_class"]["vehicle"]
    assert (v["counts"]["num_gt"], v["counts"]["num_gt_all"], v["counts"]["num_hit"]) == (2, 10, 0)
    assert v["EPA"] == pytest.approx(0 / 2 - 0.5 * 4 / 10)
    assert (v["minFDE"], v["MR"]) == (pytest.approx(3.0), 1.0)
    assert m["per_class"]["pedestrian"]["EPA"] == 1.0 and m["meta"]["subset"] == "cued"
    amb = evaluate(res, gt, "val", EvalConfig(future_steps=T, subset="ambiguous"))["per_class"]["vehicle"]
    assert amb["EPA"] == pytest.approx(3 / 5 - 0.5 * 4 / 10) and amb["MR"] == pytest.approx(2 / 5)


def test_subsets_need_cue_records(tmp_path):
    with pytest.raises(ValueError, match="subset must be one of all, ambiguous, cued, got 'signalled'"):
        EvalConfig(subset="signalled")
    plain = GroundTruth(make_fake_nuscenes(tmp_path / "nocues", cues=False), future_steps=T)
    with pytest.raises(UserError, match="--subset cued needs simscenes_cues.json"):
        evaluate(results_from_gt(plain), plain, "val", EvalConfig(future_steps=T, subset="cued"))


def test_identity_switch(gt):
    # The pedestrian's track id changes at sample 3: 1 switch among 6 boxes, 5 matches. TP scores reach
    # recall 5/6, so 32 of 40 recall levels (0.1 + i * 0.9 / 39 <= 5/6) are reached, each with
    # MOTAR = 1 - (0 + 1 + 0 - (1/6) * 6) / 5 = 1; AMOTA = 32 / 40.
    m = evaluate(results_from_gt(gt, ped_id_switch_at=3), gt, "val", CFG)
    p = m["per_class"]["pedestrian"]
    assert p["IDS"] == 1 and p["AMOTA"] == pytest.approx(32 / 40)
    assert m["per_class"]["vehicle"]["AMOTA"] == pytest.approx(1.0)
    # track ages: the pedestrian's boxes are 0, 1, 2 keyframes old under each id, all on their agent
    ages = {k: (v["boxes"], v["on_agent"]) for k, v in p["on_agent_by_track_age"].items() if v["boxes"]}
    assert ages == {"0": (2, 1.0), "1-2": (4, 1.0)}
    unswitched = evaluate(results_from_gt(gt), gt, "val", CFG)["per_class"]["pedestrian"]["on_agent_by_track_age"]
    assert [unswitched[k]["boxes"] for k in ("0", "1-2", "3-9")] == [1, 2, 3]


def test_markdown_table(gt):
    md = format_markdown(evaluate(results_from_gt(gt, extra_fp=True), gt, "val", CFG))
    assert "| EPA ↑ | 0.800 (10) | 1.000 (4) | 0.900 |" in md  # (n): the GT agents with a full future
    assert "Agents counted (n in brackets): EPA over the GT agents with a full future; minADE over every " in md
    assert "Boxes within 2 m of an agent, by track age [keyframes] (boxes): vehicle: 0 " in md
    assert "Evaluation time" in md


def test_missing_sample_is_a_user_error(gt):
    r = results_from_gt(gt)
    del r.samples["sample_1_3"]
    with pytest.raises(UserError, match="lack 1 of the 6 samples.*sample_1_3"):
        evaluate(r, gt, "val", CFG)


def test_cli_writes_json_and_markdown(gt, tmp_path, capsys):
    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt, extra_fp=True))
    out = tmp_path / "metrics.json"
    rc = main(["eval", "--results", str(res), "--data", str(gt.reader.root), "--future-steps", str(T),
               "--out", str(out)])
    assert rc == 0
    m = json.loads(out.read_text())
    assert m["per_class"]["vehicle"]["EPA"] == pytest.approx(0.8)
    assert out.with_suffix(".md").read_text().startswith("Split `val`")
    assert "| EPA ↑ | 0.800 (10) |" in capsys.readouterr().out


def test_cli_malformed_results_names_sample_and_field(gt, tmp_path, capsys):
    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt))
    data = json.loads(res.read_text())
    data["results"]["sample_1_2"][0]["translation"] = [1.0, 2.0]
    res.write_text(json.dumps(data))
    rc = main(["eval", "--results", str(res), "--data", str(gt.reader.root)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "sample sample_1_2, box 0: field 'translation'" in err
    res.write_text("{not json")
    assert main(["eval", "--results", str(res), "--data", str(gt.reader.root)]) == 2
    assert "not valid JSON" in capsys.readouterr().err


def test_cli_random_bytes_results_file_is_one_line(gt, tmp_path, capsys):
    res = tmp_path / "results.json"
    res.write_bytes(bytes(range(128, 256)) * 20)  # no UTF-8 text
    assert main(["eval", "--results", str(res), "--data", str(gt.reader.root), "--no-progress"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"vip3d eval: error: {res}: not a JSON text file (byte 0 is not utf-8); write one with `vip3d predict`"]


@pytest.mark.parametrize("flag, value, message", [
    ("--future-steps", "0", "--future-steps must be >= 1, got 0"),
    ("--fp-penalty", "-3", "--fp-penalty must be a finite number >= 0, got -3.0"),
    ("--fp-penalty", "nan", "--fp-penalty must be a finite number >= 0, got nan"),
    ("--min-score", "nan", "--min-score must be a finite number, got nan"),
])
def test_cli_bad_flag_values_are_one_line(gt, tmp_path, capsys, flag, value, message):
    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt))
    assert main(["eval", "--results", str(res), "--data", str(gt.reader.root), "--no-progress", flag, value]) == 2
    assert capsys.readouterr().err.splitlines() == [f"vip3d eval: error: {message}"]


def test_cli_unwritable_out_fails_before_the_table(gt, tmp_path, capsys):
    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt))
    (tmp_path / "afile").write_text("")
    args = ["eval", "--results", str(res), "--data", str(gt.reader.root), "--future-steps", str(T), "--no-progress"]
    out = tmp_path / "afile" / "metrics.json"
    assert main([*args, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [f"vip3d eval: error: --out {out}: {tmp_path / 'afile'} is a file, not a folder"]
    assert captured.out == ""  # no table printed before the failure
    # the Markdown beside it is a folder: also said before the evaluation
    (tmp_path / "m.md").mkdir()
    assert main([*args, "--out", str(tmp_path / "m.json")]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [f"vip3d eval: error: --out {tmp_path / 'm.md'} is a folder; give a file name"]
    assert captured.out == "" and not (tmp_path / "m.json").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_cli_read_only_out_folder_is_one_line(gt, tmp_path, capsys):
    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        assert main(["eval", "--results", str(res), "--data", str(gt.reader.root), "--no-progress",
                     "--out", str(locked / "m.json")]) == 2
        [line] = capsys.readouterr().err.splitlines()
        assert line.startswith(f"vip3d eval: error: --out {locked / 'm.json'}: cannot write in {locked}")
    finally:
        locked.chmod(0o755)


def test_results_file_round_trip(gt, tmp_path):
    r = results_from_gt(gt)
    save_results(tmp_path / "r.json", r)
    back = load_results(tmp_path / "r.json")
    a, b = r.samples["sample_1_1"], back.samples["sample_1_1"]
    np.testing.assert_allclose(a.trajectories, b.trajectories, atol=1e-4)
    assert list(b.tracking_ids) == list(a.tracking_ids) and back.meta == {"method": "gt"}
    assert not list(tmp_path.glob(".*tmp"))  # no temporary file left behind


def test_cli_max_range_caps_the_class_ranges(gt, tmp_path, capsys):
    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt))
    full, near = tmp_path / "full.json", tmp_path / "near.json"
    args = ["eval", "--results", str(res), "--data", str(gt.reader.root), "--future-steps", str(T), "--no-progress"]
    assert main([*args, "--out", str(full)]) == 0
    assert main([*args, "--out", str(near), "--max-range", "0.01"]) == 0
    f, n = json.loads(full.read_text()), json.loads(near.read_text())
    assert f["per_class"]["vehicle"]["counts"]["num_gt"] > 0
    assert n["per_class"]["vehicle"]["counts"]["num_gt"] == 0 == n["per_class"]["pedestrian"]["counts"]["num_gt"]
    assert n["meta"]["config"]["class_range_m"] == {"vehicle": 0.01, "pedestrian": 0.01}
    assert main(["eval", "--results", str(res), "--data", str(gt.reader.root), "--max-range", "-3"]) == 2
    assert "--max-range must be > 0" in capsys.readouterr().err


def test_an_empty_split_is_one_line_not_a_table_of_zeros(tmp_path, capsys):
    """One scene: it is all train, val has no sample; eval refuses it instead of scoring nothing."""
    data = make_fake_nuscenes(tmp_path / "one", num_scenes=1, num_samples=3)
    res = tmp_path / "results.json"
    save_results(res, ResultsFile({}, {}))
    assert main(["eval", "--results", str(res), "--data", str(data), "--no-progress"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.splitlines() == [
        f"vip3d eval: error: {data}: split 'val' has no samples (0 of its 1 scene(s) are in it), nothing to "
        "evaluate; choose another --split, or generate 2 or more scenes so that val gets one"]


def test_cli_full_disk_is_one_line_and_keeps_the_old_metrics(gt, tmp_path, capsys, monkeypatch):
    """ENOSPC while writing --out (simulated: syncing the temp file to disk fails, no file name in the
    error): one line naming the file, no table printed, the old metrics.json and .md as they were, no temp file."""
    import errno

    res = tmp_path / "results.json"
    save_results(res, results_from_gt(gt))
    out = tmp_path / "out" / "m.json"
    out.parent.mkdir()
    out.write_text("old json")
    out.with_suffix(".md").write_text("old md")

    def full_disk(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full_disk)
    assert main(["eval", "--results", str(res), "--data", str(gt.reader.root), "--future-steps", str(T),
                 "--no-progress", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.splitlines() == [
        f"vip3d eval: error: cannot write {out}: No space left on device (free some space, then run the same "
        "command again; what was finished is kept)"]
    assert sorted(p.name for p in out.parent.iterdir()) == ["m.json", "m.md"]
    assert out.read_text() == "old json" and out.with_suffix(".md").read_text() == "old md"


def test_scenes_scores_those_scenes_of_the_split_only(tmp_path):
    gt3 = GroundTruth(make_fake_nuscenes(tmp_path / "ds3", num_scenes=3), future_steps=T)  # val: scenes 1 and 2
    r = results_from_gt(gt3)
    for token in gt3.reader.scene("scene-0002").sample_tokens:
        del r.samples[token]
    with pytest.raises(UserError, match="lack 6 of the 12 samples"):
        evaluate(r, gt3, "val", CFG)
    m = evaluate(r, gt3, "val", CFG, scenes=["scene-0001"])
    assert (m["meta"]["num_scenes"], m["meta"]["num_samples"], m["mean"]["EPA"]) == (1, 6, 1.0)
    with pytest.raises(UserError, match="scene 'scene-0000' is not in split 'val'"):
        evaluate(r, gt3, "val", CFG, scenes=["scene-0000"])


def test_frame_yaw_benchmark_bands_moving_agents_by_their_box_yaw_error(gt, tmp_path, load_benchmark):
    """benchmarks/frame_yaw.py: perfect results put every moving matched agent at 0 deg, a hit, its best
    mode ending all the way along its move; pedestrians' boxes turned 90 deg land at 90 deg (mod 180
    too), still hits (the trajectories are the GT's), and a result that stops short reads its share."""
    bench = load_benchmark("frame_yaw")
    path = tmp_path / "r.json"
    save_results(path, results_from_gt(gt))
    rows = bench.yaw_errors(path, gt, "val", 0.5, CFG)
    assert rows["vehicle"] and rows["pedestrian"]
    for name in ("vehicle", "pedestrian"):
        a = np.array(rows[name])
        assert np.allclose(a[:, :2], 0.0, atol=1e-6) and a[:, 2].all() and np.allclose(a[:, 3], 1.0)
    save_results(path, results_from_gt(gt, ped_box=(1.0, np.pi / 2, 0.0)))
    peds = np.array(bench.yaw_errors(path, gt, "val", 0.5, CFG)["pedestrian"])
    assert np.allclose(peds[:, :2], 90.0, atol=1e-4) and peds[:, 2].all()
    assert f"60-120 deg: n {len(peds)} hit 1.00 along 1.00" in bench.table([tuple(r) for r in peds], 0)
    short = results_from_gt(gt)
    for p in short.samples.values():  # every mode ends half way from the box to its GT end
        p.trajectories[:, :, -1] = (p.trajectories[:, :, -1] + p.translation[:, None, :2]) / 2
    save_results(path, short)
    cars = np.array(bench.yaw_errors(path, gt, "val", 0.5, CFG)["vehicle"])
    assert np.allclose(cars[:, 3], 0.5)
