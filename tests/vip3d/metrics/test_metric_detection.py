"""nuScenes-style AP on hand-built samples (values worked out from calc_ap's definition)."""
import numpy as np
import pytest

from vip3d.metrics.detection import (DetectionSample, average_precision, calc_ap, interpolated_precision,
                                     match_greedy, mean_average_precision)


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
