"""benchmarks/head_vs_predictor.py: the best mode's final error, the move over the horizon, the inputs a
variant takes away, and the banded table, on hand-built cases."""
import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from vip3d.baselines.predictor import AgentBatch

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("head_vs_predictor", REPO / "benchmarks" / "head_vs_predictor.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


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
