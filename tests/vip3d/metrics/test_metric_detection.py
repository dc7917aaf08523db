"""nuScenes-style AP on hand-built samples (values worked out from calc_ap's definition)."""
import numpy as np
import pytest

from vip3d.metrics.detection import (BoxAttributes, DetectionSample, aligned_iou, average_precision, calc_ap,
                                     interpolated_precision, match_greedy, mean_average_precision,
                                     quaternion_yaws, true_positive_errors, yaw_error)


def S(pred_xy, scores, gt_xy):
    return DetectionSample(np.array(pred_xy, float).reshape(-1, 2), np.array(scores, float),
                           np.array(gt_xy, float).reshape(-1, 2))


def test_perfect_detector_has_ap_one():
    assert average_precision([S([[0.1, 0.0]], [0.9], [[0.0, 0.0]])], 0.5) == pytest.approx(1.0)


def test_false_positive_ranked_first():
    # rec = [0, 1], prec = [0, 0.5] -> precision 0.5 r; AP = mean_{r=.11..1} max(0.5 r - 0.1, 0) / 0.9
    # = (0.5 * sum_{r=.20..1} r - 0.1 * 81) / 90 / 0.9 = (24.3 - 8.1) / 81 = 0.2
    samples = [S([[30.0, 0.0], [0.1, 0.0]], [0.9, 0.8], [[0.0, 0.0]])]
    assert average_precision(samples, 2.0) == pytest.approx(0.2)


def test_half_recall():
    # one TP for two GT: precision 1 up to recall 0.5, 0 beyond -> 40 bins of 0.9 / 90 / 0.9 = 4/9
    samples = [S([[0.0, 0.0]], [0.9], [[0.0, 0.0], [10.0, 0.0]])]
    assert average_precision(samples, 0.5) == pytest.approx(4.0 / 9.0)


def test_distance_thresholds_are_strict_and_per_threshold():
    samples = [S([[1.0, 0.0]], [0.9], [[0.0, 0.0]])]  # 1.0 m off
    out = mean_average_precision({"vehicle": samples})
    assert out["AP_by_threshold"]["vehicle"] == pytest.approx({"0.5": 0.0, "1": 0.0, "2": 1.0, "4": 1.0})
    assert out["AP"]["vehicle"] == pytest.approx(0.5)
    assert out["mAP"] == pytest.approx(0.5)


def test_equal_scores_follow_the_devkit_order():
    # Equal scores: the devkit processes the later prediction first, here the false positive, so
    # AP is 0.2 (as in test_false_positive_ranked_first), not 1.0.
    samples = [S([[0.1, 0.0], [30.0, 0.0]], [0.8, 0.8], [[0.0, 0.0]])]
    is_tp, scores = match_greedy(samples, 2.0)
    assert is_tp.tolist() == [False, True]
    assert average_precision(samples, 2.0) == pytest.approx(0.2)


def test_a_gt_box_is_taken_once_and_matching_stays_in_its_sample():
    samples = [S([[0.0, 0.0], [0.2, 0.0]], [0.9, 0.8], [[0.0, 0.0]]),  # second one is a duplicate
               S([[0.0, 0.0]], [0.7], np.zeros((0, 2)))]  # a box where sample 2 has no GT
    is_tp, scores = match_greedy(samples, 2.0)
    assert is_tp.tolist() == [True, False, False]
    assert scores.tolist() == [0.9, 0.8, 0.7]


def test_empty_predictions_all_false_positives_and_no_gt():
    assert average_precision([S(np.zeros((0, 2)), [], [[0.0, 0.0]])], 2.0) == 0.0
    assert average_precision([S([[50.0, 0.0], [60.0, 0.0]], [0.9, 0.8], [[0.0, 0.0]])], 2.0) == 0.0
    assert average_precision([S([[0.0, 0.0]], [0.9], np.zeros((0, 2)))], 2.0) == 0.0
    assert average_precision([], 2.0) == 0.0
    assert interpolated_precision(np.zeros(0, bool), 3).tolist() == [0.0] * 101


def test_calc_ap_clips_low_precision_and_low_recall():
    prec = np.full(101, 0.1)
    assert calc_ap(prec) == 0.0
    prec = np.zeros(101)
    prec[:12] = 1.0  # only recall 0..0.11 reached: the single bin above min_recall counts
    assert calc_ap(prec) == pytest.approx(0.9 / 90 / 0.9)


def A(sizes, yaws, velocities):
    return BoxAttributes(np.array(sizes, float).reshape(-1, 3), np.array(yaws, float),
                         np.array(velocities, float).reshape(-1, 2))


def test_true_positive_errors_by_hand():
    # Two GT, two true positives scored 0.9 and 0.6: recall 0.5 then 1. The confidence at recall r is
    # 0.9 up to 0.5, then falls linearly to 0.6 at 1, so the running mean over matches reads e1 up to
    # r = 0.5 and goes linearly to m = (e1 + e2) / 2 at r = 1. Averaged over r = 0.11 .. 1 (90 points):
    # (40 e1 + 50 (e1 + 0.51 (m - e1))) / 90 = e1 + 0.28333.. (m - e1).
    w = 25.5 / 90
    pred = S([[0.5, 0.0], [11.5, 0.0]], [0.9, 0.6], [])
    gt_xy = np.array([[0.0, 0.0], [10.0, 0.0]])
    pred_attr = A([[2, 4, 1.5], [2, 1, 1]], [-3.0, 0.7], [[0, 0], [1, 1]])
    gt_attr = A([[2, 4, 1.5], [1, 1, 1]], [3.0, 0.7], [[3, 4], [np.nan, np.nan]])  # unknown velocity
    errs = true_positive_errors([DetectionSample(pred.pred_xy, pred.pred_scores, gt_xy, pred_attr, gt_attr)])
    assert errs["ATE"] == pytest.approx(0.5 + w * (1.0 - 0.5))  # e = 0.5, 1.5
    e1 = 2 * np.pi - 6.0  # yaw 3 against -3: 6 rad apart, 0.28 the short way round
    assert errs["AOE"] == pytest.approx(e1 + w * (e1 / 2 - e1))
    assert errs["ASE"] == pytest.approx(w * 0.25)  # e = 0, then 1 - IoU 1/2
    assert errs["AVE"] == pytest.approx(5.0)  # the NaN velocity is left out of the running mean


def test_true_positive_errors_without_matches_or_recall_are_one():
    one = dict.fromkeys(("ATE", "ASE", "AOE", "AVE"), 1.0)
    none = A(np.zeros((0, 3)), [], np.zeros((0, 2)))
    box = A([[1, 1, 1]], [0.0], [[0, 0]])
    assert true_positive_errors([DetectionSample(np.zeros((0, 2)), np.zeros(0), np.zeros((1, 2)), none, box)]) == one
    assert true_positive_errors([DetectionSample(np.zeros((1, 2)), np.ones(1), np.zeros((0, 2)), box, none)]) == one
    far = DetectionSample(np.array([[50.0, 0.0]]), np.ones(1), np.zeros((1, 2)), box, box)
    assert true_positive_errors([far]) == one
    # one true positive of 20 GT boxes: recall 0.05 never reaches the 0.1 the errors are read above
    gts = np.stack([np.arange(20) * 10.0, np.zeros(20)], axis=1)
    many = A(np.ones((20, 3)), np.zeros(20), np.zeros((20, 2)))
    assert true_positive_errors([DetectionSample(np.zeros((1, 2)), np.ones(1), gts, box, many)]) == one
    with pytest.raises(ValueError, match="pred_attr"):
        true_positive_errors([S([[0, 0]], [1.0], [[0, 0]])])


def test_box_error_helpers():
    assert aligned_iou([[2, 4, 1.5]], [[2, 4, 1.5]]).tolist() == [1.0]
    assert aligned_iou([[2, 2, 2]], [[1, 1, 1]])[0] == pytest.approx(1 / 8)
    assert aligned_iou([[2, 1, 1]], [[1, 2, 1]])[0] == pytest.approx(1 / 3)  # intersection 1, union 3
    assert yaw_error([0.1, 3.0, -3.1], [-0.1, -3.0, 3.1]) == pytest.approx([0.2, 2 * np.pi - 6.0, 2 * np.pi - 6.2])
    yaws = np.array([0.0, 0.5, -2.0, np.pi - 0.01])
    q = np.stack([np.cos(yaws / 2), 0 * yaws, 0 * yaws, np.sin(yaws / 2)], axis=1) * 3.0  # not normalised
    assert quaternion_yaws(q) == pytest.approx(yaws)
