"""minADE / minFDE / miss rate on hand-built trajectories with known answers."""
import numpy as np
import pytest

from vip3d.metrics.prediction import full_future, is_miss, last_valid_index, min_ade_k, min_fde_k, miss_rate

GT = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])  # (1, 3, 2)
# mode 0: 1 m to the side at every step (ADE 1, FDE 1); mode 1: exact, then 2 m short at the end
PRED = np.array([[[[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]],
                  [[1.0, 0.0], [2.0, 0.0], [5.0, 0.0]]]])  # (1, 2, 3, 2)


def test_full_future_all_modes():
    assert min_ade_k(PRED, GT) == pytest.approx([2.0 / 3.0])  # mode 1: (0 + 0 + 2) / 3
    assert min_fde_k(PRED, GT) == pytest.approx([1.0])  # mode 0
    assert is_miss(PRED, GT).tolist() == [0.0]
    assert is_miss(PRED, GT, definition="max_distance").tolist() == [0.0]  # mode 0 stays within 1 m


def test_top_k_uses_best_scored_modes_and_threshold_edges():
    scores = np.array([[0.2, 0.8]])
    assert min_ade_k(PRED, GT, k=1, mode_scores=scores) == pytest.approx([2.0 / 3.0])
    assert min_fde_k(PRED, GT, k=1, mode_scores=scores) == pytest.approx([2.0])
    # minFDE exactly 2.0 is not a miss for the paper's rule (> 2 m) ...
    assert is_miss(PRED, GT, k=1, mode_scores=scores).tolist() == [0.0]
    # ... but is one for nuScenes' max-distance rule (>= 2 m).
    assert is_miss(PRED, GT, k=1, mode_scores=scores, definition="max_distance").tolist() == [1.0]


def test_tied_mode_scores_prefer_the_higher_mode_index_like_the_devkit():
    tied = np.array([[0.5, 0.5]])
    assert min_fde_k(PRED, GT, k=1, mode_scores=tied) == pytest.approx([2.0])  # mode 1


def test_partial_future_uses_valid_steps_and_last_valid_step():
    valid = np.array([[True, True, False]])
    assert last_valid_index(valid).tolist() == [1]
    assert min_ade_k(PRED, GT, valid) == pytest.approx([0.0])  # mode 1 exact on steps 0, 1
    assert min_fde_k(PRED, GT, valid) == pytest.approx([0.0])  # at step 1
    assert full_future(valid).tolist() == [False]
    gap = np.array([[True, False, True]])  # a hole in the middle: ADE over steps 0 and 2
    assert min_ade_k(PRED, GT, gap) == pytest.approx([1.0])  # mode 0: (1 + 1) / 2; mode 1: (0 + 2) / 2


def test_agent_without_valid_step_is_nan_and_left_out_of_the_rate():
    pred = np.concatenate([PRED, PRED + np.array([0.0, 10.0])])  # agent 1: 10 m off everywhere
    gt = np.concatenate([GT, GT])
    valid = np.array([[True, True, True], [False, False, False]])
    assert np.isnan(min_ade_k(pred, gt, valid)[1])
    assert np.isnan(min_fde_k(pred, gt, valid)[1])
    assert miss_rate(pred, gt, valid) == 0.0
    assert miss_rate(pred, gt) == 0.5  # with agent 1's future valid it misses


def test_empty_inputs():
    pred = np.zeros((0, 6, 12, 2))
    gt = np.zeros((0, 12, 2))
    assert min_ade_k(pred, gt).shape == (0,)
    assert min_fde_k(pred, gt).shape == (0,)
    assert np.isnan(miss_rate(pred, gt))


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="gt must be"):
        min_ade_k(PRED, GT[:, :2])
    with pytest.raises(ValueError, match="mode_scores"):
        min_ade_k(PRED, GT, k=1)
