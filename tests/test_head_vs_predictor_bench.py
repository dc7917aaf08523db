"""benchmarks/head_vs_predictor.py: the best mode's final error, the move over the horizon, the inputs a
variant takes away, and the banded table, on hand-built cases."""
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from vip3d.baselines.predictor import AgentBatch

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("head_vs_predictor")


def test_min_final_error_takes_the_best_mode_at_each_agents_last_valid_step(bench):
    future = np.zeros((2, 3, 2))
    future[0, :, 0] = [1.0, 2.0, 3.0]  # agent 0: valid to the end, ends at (3, 0)
    future[1, :, 1] = [1.0, 2.0, 9.0]  # agent 1: its last step is invalid, so it ends at (0, 2)
    valid = np.array([[True, True, True], [True, True, False]])
    traj = np.zeros((2, 2, 3, 2))
    traj[0, 0, 2] = [0.0, 4.0]  # 5 m from (3, 0)
    traj[0, 1, 2] = [3.0, 1.0]  # 1 m: the best
    traj[1, 0, 1] = [0.0, 2.5]  # 0.5 m at step 1; its step 2 (far off) is not scored
    traj[1, 0, 2] = [50.0, 50.0]
    traj[1, 1, 1] = [2.0, 2.0]  # 2 m
    np.testing.assert_allclose(bench.min_final_error(traj, future, valid), [1.0, 0.5])


def _batch(n=2):
    return AgentBatch(past=torch.ones(n, 4, 2), past_valid=torch.ones(n, 4, dtype=torch.bool),
                      attrs=torch.arange(6.0).repeat(n, 1), map=torch.zeros(n, 1, 2, 8),
                      map_valid=torch.ones(n, 1, 2, dtype=torch.bool), query=torch.ones(n, 5),
                      future=torch.tensor([[[3.0, 4.0], [6.0, 8.0]], [[1.0, 0.0], [9.0, 9.0]]]),
                      future_valid=torch.tensor([[True, True], [True, False]]))


def test_move_over_horizon_is_the_distance_to_the_last_valid_future_point(bench):
    np.testing.assert_allclose(bench.move_over_horizon(_batch()), [10.0, 1.0])


def test_inputs_of_zeroes_what_a_variant_leaves_out_and_keeps_the_original(bench):
    batch = _batch()
    cut = bench.inputs_of(batch, bench.Variant("x", bench.SMALL, past=False, velocity=False))
    assert cut.query is None and not cut.past_valid.any() and not cut.past.any()
    assert cut.attrs[:, 4:6].abs().sum() == 0 and torch.equal(cut.attrs[:, :4], batch.attrs[:, :4])
    assert batch.past_valid.all() and batch.attrs[0, 4] == 4.0 and batch.query is not None  # untouched
    kept = bench.inputs_of(batch, bench.Variant("y", bench.SMALL, query=True))
    assert kept.query is batch.query and torch.equal(kept.past, batch.past) and kept.map_valid.all()
    no_map = bench.inputs_of(batch, bench.Variant("z", bench.SMALL, map=False))
    assert not no_map.map_valid.any() and batch.map_valid.all() and torch.equal(no_map.past, batch.past)


def test_table_bands_agents_by_class_and_move(bench):
    label = np.array([0, 0, 1, 1])
    move = np.array([0.5, 12.0, 5.0, 5.0])
    text = bench.table({"row": np.array([0.1, 3.0, 1.0, 2.5])}, label, move)
    header, _, row = text.splitlines()
    assert "vehicle, moves < 1 m (1)" in header and "pedestrian, >= 4 m (2)" in header and "all (4)" in header
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[0] == "row"
    assert cells[1] == "1.00 / 0.10" and cells[3] == "0.00 / 3.00"  # vehicles: < 1 m, >= 10 m
    assert cells[2] == "-" and cells[6] == "0.50 / 1.75"  # no vehicle at 1-10 m; the two walking pedestrians
    assert cells[7] == "0.50 / 1.75"  # all four: two within 2 m


@pytest.mark.slow
def test_benchmark_runs_end_to_end_on_the_fake_dataset_and_reads_its_cache_back(bench, tmp_path, capsys):
    """An untrained tiny model that reports every box: the ViP3D passes, two predictor rows (a few
    steps each), the cache written; a second run from the cache alone gives the same table."""
    from dataclasses import replace

    sys.path.insert(0, str(REPO / "tests" / "vip3d"))
    from fake_nuscenes import make_fake_nuscenes

    from vip3d.config import CPU_TINY, to_dict
    from vip3d.model import build_model

    root = make_fake_nuscenes(tmp_path / "ds")
    rules = replace(CPU_TINY.model.track_rules, birth_score=0.0, miss_score=0.0)
    cfg = replace(CPU_TINY, model=replace(CPU_TINY.model, track_rules=rules))
    torch.manual_seed(0)
    torch.save({"model": build_model(cfg.model).state_dict(), "config": to_dict(cfg)}, tmp_path / "ckpt.pt")
    args = ["--checkpoint", str(tmp_path / "ckpt.pt"), "--data", str(root), "--cache", str(tmp_path / "pairs.pt"),
            "--rows", "class and size alone", "the query alone", "--steps", "3",
            "--match-m", "60"]  # an untrained model tracks nothing within 2 m of an agent
    bench.main(args + ["--out", str(tmp_path / "first.md")])
    first = capsys.readouterr().out
    n_train, n_val = (int(n) for n in re.search(r"(\d+) training agents, (\d+) matched val tracks", first).groups())
    assert n_train > 0 and n_val > 0
    saved = torch.load(tmp_path / "pairs.pt", weights_only=False)
    assert len(saved["label"]) == n_val == len(saved["inputs"]) and saved["head"].shape[0] == n_val
    assert saved["head"].shape[1:] == (cfg.model.prediction.num_modes, cfg.model.prediction.future_steps, 2)
    assert np.isfinite(saved["head"]).all() and saved["inputs"].query.shape[1] == cfg.model.head.hidden_dim
    rows = [line for line in (tmp_path / "first.md").read_text().splitlines() if line.startswith("| ")]
    assert [r.split(" | ")[0] for r in rows[1:]] == [
        "| ViP3D's own head", "| 3000 x 32: the query alone, no map (+ class, size)",
        "| 3000 x 32: class and size alone, no map"]
    # the second run trains the same rows on the cached passes (the checkpoint is not read again)
    (tmp_path / "ckpt.pt").unlink()
    bench.main(args + ["--out", str(tmp_path / "second.md")])
    assert (tmp_path / "second.md").read_text() == (tmp_path / "first.md").read_text()
