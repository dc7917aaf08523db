"""EPA on hand-built frames: matching, hits, false positives, partial futures, ties, subsets."""
import numpy as np
import pytest

from vip3d.metrics.epa import EPAConfig, EPACounts, epa_frame, epa_frame_by_motion, epa_frame_by_range, match_agents, mean_over_types


def _scenario():
    """Three GT vehicles (C without a full future) and four predictions (one far away).

    A at (0, 0) goes to (5, 0), (10, 0); p0 at (0.5, 0): mode 0 ends 1 m off (hit), mode 1 2 m off.
    B at (10, 0) goes to (15, 0), (20, 0); p1 at (10, 1.5) ends at (25, 0): 5 m off (matched, miss).
    C at (30, 0) is annotated one more step only, at (31, 0); p2 at (30.5, 0) is 1 m off there.
    p3 at (50, 0) matches nothing: a false positive.
    """
    gt_xy = np.array([[0.0, 0.0], [10.0, 0.0], [30.0, 0.0]])
    gt_future = np.array([[[5.0, 0.0], [10.0, 0.0]], [[15.0, 0.0], [20.0, 0.0]], [[31.0, 0.0], [0.0, 0.0]]])
    gt_valid = np.array([[True, True], [True, True], [True, False]])
    pred_xy = np.array([[0.5, 0.0], [10.0, 1.5], [30.5, 0.0], [50.0, 0.0]])
    pred_trajs = np.array([
        [[[5.0, 0.0], [11.0, 0.0]], [[6.0, 0.0], [12.0, 0.0]]],
        [[[15.0, 0.0], [25.0, 0.0]], [[15.0, 0.0], [25.0, 0.0]]],
        [[[32.0, 0.0], [99.0, 0.0]], [[32.0, 0.0], [99.0, 0.0]]],
        [[[50.0, 0.0], [50.0, 0.0]], [[50.0, 0.0], [50.0, 0.0]]],
    ])
    return pred_xy, pred_trajs, gt_xy, gt_future, gt_valid


def test_scenario_counts_and_epa():
    c = epa_frame(*_scenario())
    assert (c.num_gt, c.num_gt_all, c.num_hit, c.num_fp, c.num_pred) == (2, 2, 1, 1, 4)
    assert c.epa() == pytest.approx((1 - 0.5 * 1) / 2)  # 0.25
    # minADE over the 3 matched agents: A 0.5 (mode 0), B 2.5, C 1.0 (its one valid step)
    assert c.min_ade == pytest.approx((0.5 + 2.5 + 1.0) / 3)
    # the same over minFDE's population, the 2 with a full future: A 0.5, B 2.5 (C has one valid step)
    assert c.min_ade_full == pytest.approx((0.5 + 2.5) / 2) and (c.ade_count, c.fde_count) == (3, 2)
    # minFDE and MR over the 2 matched agents with a full future: A 1, B 5
    assert c.min_fde == pytest.approx(3.0)
    assert c.miss_rate == pytest.approx(0.5)


def test_counts_sum_over_frames():
    c = epa_frame(*_scenario()) + epa_frame(*_scenario())
    assert (c.num_gt, c.num_hit, c.num_fp) == (4, 2, 2)
    assert c.epa() == pytest.approx((2 - 0.5 * 2) / 4)
    assert c.epa(fp_penalty=0.0) == pytest.approx(0.5)


def test_bipartite_matching_beats_nearest_first():
    # Greedy nearest-first pairs p0 with g0 (1.0 m) and leaves p1 alone; the Hungarian matching on the
    # gated cost matches both (p0-g1 1.9 m, p1-g0 1.5 m), so there is no false positive.
    gt_xy = np.array([[0.0, 0.0], [2.9, 0.0]])
    pred_xy = np.array([[1.0, 0.0], [-1.5, 0.0]])
    assert match_agents(pred_xy, gt_xy).tolist() == [1, 0]
    future = np.zeros((2, 1, 2))
    trajs = np.zeros((2, 1, 1, 2))
    c = epa_frame(pred_xy, trajs, gt_xy, future, np.ones((2, 1), bool))
    assert (c.num_fp, c.num_hit) == (0, 2)


def test_thresholds_are_inclusive():
    gt_xy = np.array([[0.0, 0.0]])
    pred_xy = np.array([[2.0, 0.0]])  # exactly tau away: matched (<=)
    future = np.array([[[10.0, 0.0]]])
    trajs = np.array([[[[12.0, 0.0]]]])  # final error exactly 2.0 m: a hit (<=)
    c = epa_frame(pred_xy, trajs, gt_xy, future, np.ones((1, 1), bool))
    assert (c.num_hit, c.num_fp) == (1, 0)
    c = epa_frame(pred_xy + [0.01, 0.0], trajs, gt_xy, future, np.ones((1, 1), bool))
    assert (c.num_hit, c.num_fp, c.num_gt) == (0, 1, 1)
    assert c.epa() == pytest.approx(-0.5)


def test_empty_predictions():
    _, _, gt_xy, gt_future, gt_valid = _scenario()
    c = epa_frame(np.zeros((0, 2)), np.zeros((0, 2, 2, 2)), gt_xy, gt_future, gt_valid)
    assert (c.num_gt, c.num_hit, c.num_fp) == (2, 0, 0)
    assert c.epa() == 0.0
    assert np.isnan(c.min_ade) and np.isnan(c.min_fde) and np.isnan(c.miss_rate)


def test_all_false_positives():
    pred_xy, pred_trajs, _, _, _ = _scenario()
    alone = epa_frame(pred_xy, pred_trajs, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((0, 2), bool))
    assert (alone.num_gt, alone.num_fp) == (0, 4)
    assert np.isnan(alone.epa())  # no GT: undefined, not -inf
    # Summed with a frame that has GT, the 4 false positives weigh in: (1 - 0.5 * (1 + 4)) / 2
    assert (alone + epa_frame(*_scenario())).epa() == pytest.approx(-0.75)


def test_gt_without_any_full_future_is_not_counted():
    pred_xy, pred_trajs, gt_xy, gt_future, gt_valid = _scenario()
    c = epa_frame(pred_xy[2:3], pred_trajs[2:3], gt_xy[2:3], gt_future[2:3], gt_valid[2:3])
    assert (c.num_gt, c.num_hit, c.num_fp) == (0, 0, 0)  # matched to C: not a false positive
    assert c.min_ade == pytest.approx(1.0)


def test_tie_two_predictions_at_the_same_distance():
    gt_xy = np.array([[0.0, 0.0]])
    pred_xy = np.array([[1.0, 0.0], [-1.0, 0.0]])
    future = np.array([[[0.0, 5.0]]])
    trajs = np.array([[[[0.0, 5.0]]], [[[0.0, 5.0]]]])
    c = epa_frame(pred_xy, trajs, gt_xy, future, np.ones((1, 1), bool))
    assert (c.num_hit, c.num_fp) == (1, 1)
    assert c.epa() == pytest.approx(0.5)


def test_subset_keeps_the_overall_false_positive_rate():
    selected = np.array([False, True, False])  # only B
    c = epa_frame(*_scenario(), gt_selected=selected)
    assert (c.num_gt, c.num_gt_all, c.num_hit, c.num_fp) == (1, 2, 0, 1)
    assert c.epa() == pytest.approx(0 / 1 - 0.5 * 1 / 2)
    assert c.min_fde == pytest.approx(5.0)


def test_mean_over_types_skips_types_without_gt():
    assert mean_over_types({"vehicle": 0.2, "pedestrian": float("nan")}) == pytest.approx(0.2)
    assert mean_over_types({"vehicle": 0.2, "pedestrian": 0.4}) == pytest.approx(0.3)
    assert np.isnan(mean_over_types({"vehicle": float("nan")}))


def test_config_rejects_nonsense():
    with pytest.raises(ValueError):
        EPAConfig(match_threshold_m=0.0)
    assert EPACounts().num_gt == 0


def test_by_range_bands_by_hand_and_their_sum_is_the_frame():
    """Ego at the origin, bands [0, 20), [20, 30), [30, inf); futures of two steps, +1 m in x per step.

    A (10, 0): p (10.5, 0) ends on it (hit). E (20.5, 0): p (19.6, 0), in the first band, ends on it
    (a hit of the second band, and no FP of the first). B (25, 0): p (25, 1) ends 5 m off (miss).
    C (35, 0): unmatched. FPs: (5, 5) in the first band, (40, 0) in the last.
    """
    gt_xy = np.array([[10.0, 0.0], [20.5, 0.0], [25.0, 0.0], [35.0, 0.0]])
    gt_future = gt_xy[:, None] + np.array([[1.0, 0.0], [2.0, 0.0]])[None]
    pred_xy = np.array([[10.5, 0.0], [19.6, 0.0], [25.0, 1.0], [5.0, 5.0], [40.0, 0.0]])
    ends = np.stack([gt_future[0], gt_future[1], gt_future[2] + [5.0, 0.0], np.full((2, 2), 5.0),
                     np.full((2, 2), 40.0)])
    trajs = ends[:, None]  # (5, 1, 2, 2)
    valid = np.ones((4, 2), bool)
    bands = epa_frame_by_range(pred_xy, trajs, gt_xy, gt_future, valid, np.zeros(2), (0.0, 20.0, 30.0, np.inf))
    got = [(c.num_gt, c.num_hit, c.num_fp, c.fde_count, c.num_gt_all) for c in bands]
    assert got == [(1, 1, 1, 1, 1), (2, 1, 0, 2, 2), (1, 0, 1, 0, 1)]
    assert [c.epa() for c in bands] == pytest.approx([1 - 0.5, 0.5, -0.5])
    near = bands[1].decomposition()
    assert (near["match"], near["hit"], near["FP penalty"]) == pytest.approx((1.0, 0.5, 0.0))
    d = bands[0].decomposition()
    assert d["match"] * d["hit"] - d["FP penalty"] == pytest.approx(bands[0].epa())
    assert np.isnan(bands[2].decomposition()["hit"])  # nothing matched there
    whole = epa_frame(pred_xy, trajs, gt_xy, gt_future, valid)
    assert sum(bands, EPACounts()) == whole and whole.epa() == pytest.approx((2 - 0.5 * 2) / 4)


def test_by_motion_bands_by_hand_count_each_full_future_agent_once_and_no_false_positive():
    """Bands [0, 1), [1, 4), [4, inf) of how far a GT agent moves over two steps.

    S (0, 0) stands still, its prediction ends on it (hit, band 0). W (10, 0) moves 2 m, its
    prediction ends 3 m off (miss, band 1). R (20, 0) moves 6 m, matched, ends on it (hit, band 2).
    F (30, 0) moves 6 m, unmatched (band 2). H (40, 0) has half a future: in no band. One FP at (5, 5).
    """
    gt_xy = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [40.0, 0.0]])
    gt_future = np.array([[[0.0, 0.0], [0.0, 0.0]], [[11.0, 0.0], [12.0, 0.0]], [[23.0, 0.0], [26.0, 0.0]],
                          [[33.0, 0.0], [36.0, 0.0]], [[41.0, 0.0], [0.0, 0.0]]])
    valid = np.ones((5, 2), bool)
    valid[4, 1] = False
    pred_xy = np.array([[0.2, 0.0], [10.0, 0.5], [20.5, 0.0], [40.0, 0.0], [5.0, 5.0]])
    ends = np.stack([gt_future[0], gt_future[1] + [0.0, 3.0], gt_future[2], gt_future[4], np.full((2, 2), 5.0)])
    bands = epa_frame_by_motion(pred_xy, ends[:, None], gt_xy, gt_future, valid, (0.0, 1.0, 4.0, np.inf))
    got = [(c.num_gt, c.fde_count, c.num_hit, c.num_fp, c.num_pred) for c in bands]
    assert got == [(1, 1, 1, 0, 0), (1, 1, 0, 0, 0), (2, 1, 1, 0, 0)]
    assert bands[2].decomposition()["match"] == pytest.approx(0.5) and bands[2].decomposition()["hit"] == 1.0
    assert bands[1].min_fde == pytest.approx(3.0)
    whole = epa_frame(pred_xy, ends[:, None], gt_xy, gt_future, valid)  # the bands hold every full-future agent
    summed = sum(bands, EPACounts())
    assert (summed.num_gt, summed.num_hit, summed.fde_count) == (whole.num_gt, whole.num_hit, whole.fde_count) == (4, 2, 3)
