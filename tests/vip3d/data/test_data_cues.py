"""Cue attributes: the encodings by hand, the cue tables read into batches, mirrored with the world."""
import math

import numpy as np
import pytest

from vip3d.data.config import DataConfig
from vip3d.data.cues import (BRAKE, HEAD, INDICATOR, balanced_weights, cue_class_counts, cue_classes,
                             cue_one_hot, cue_probabilities, head_class, indicator_class, mean_cues,
                             mirror_cues)
from vip3d.data.dataset import ClipDataset

CFG = DataConfig(image_hw=(112, 200), max_agents=8, max_polylines=16, clip_len=1)


def test_indicator_classes_are_the_lamps_lit_now():
    assert indicator_class({"turn_signal": "left", "indicator_lit": True}) == 1
    assert indicator_class({"turn_signal": "right", "indicator_lit": True}) == 2
    assert indicator_class({"turn_signal": "hazard", "indicator_lit": True}) == 3
    assert indicator_class({"turn_signal": "left", "indicator_lit": False}) == 0  # the dark blink phase
    assert indicator_class({"turn_signal": "off", "indicator_lit": True}) == 0


def test_head_class_is_relative_to_the_body_and_wraps():
    assert head_class(0.3, 0.0) == 0
    assert head_class(1.3, 0.0) == 1 and head_class(-1.3, 0.0) == 2
    assert head_class(math.pi - 0.1, -math.pi + 0.2) == 0  # 0.3 rad apart across the wrap
    assert head_class(3.0, 1.0) == 1


def test_cue_classes_apply_by_class():
    rec = {"turn_signal": "right", "indicator_lit": True, "brake": True, "head_yaw": None}
    classes, valid = cue_classes(rec, 0, 0.0)
    assert classes.tolist() == [2, 1, 0] and valid.tolist() == [True, True, False]
    classes, valid = cue_classes({"head_yaw": 2.0, "brake": False}, 1, 0.5)
    assert classes.tolist() == [0, 0, 1] and valid.tolist() == [False, False, True]
    assert not cue_classes(None, 0, 0.0)[1].any()  # no cue tables (nuScenes): nothing known
    assert not cue_classes({"head_yaw": None}, 1, 0.0)[1].any()


def test_mirror_swaps_left_and_right():
    classes = np.array([[1, 1, 2], [3, 0, 0], [0, 1, 1]])
    assert mirror_cues(classes).tolist() == [[2, 1, 1], [3, 0, 0], [0, 1, 2]]


def test_cue_one_hot_per_attribute_zeros_where_not_valid():
    np.testing.assert_array_equal(cue_one_hot(np.array([1, 0, 2]), np.array([True, True, False])),
                                  [0, 1, 0, 0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(cue_one_hot(np.array([0, 0, 2]), np.array([False, False, True])),
                                  [0, 0, 0, 0, 0, 0, 0, 0, 1])


def test_cue_probabilities_softmax_per_attribute_of_the_class():
    logits = np.zeros((2, 9))
    logits[0, 1] = np.log(3.0)  # vehicle: indicator "left" 3x as likely as each other class
    p = cue_probabilities(logits, np.array([0, 1]))
    np.testing.assert_allclose(p[0], [1 / 6, 1 / 2, 1 / 6, 1 / 6, 0.5, 0.5, 0, 0, 0])
    np.testing.assert_allclose(p[1], [0, 0, 0, 0, 0, 0, 1 / 3, 1 / 3, 1 / 3])


def test_mean_cues_averages_each_attribute_over_the_frames_that_know_it():
    rows = np.array([[0, 1, 0, 0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 1, 0, 0, 0]])
    np.testing.assert_allclose(mean_cues(rows), [0.5, 0.5, 0, 0, 0.5, 0.5, 0, 0, 0])
    np.testing.assert_array_equal(mean_cues(np.zeros((0, 9))), np.zeros(9))


def test_balanced_weights_by_hand():
    # 90 none, 6 left, 4 right, 0 both: n / (4 n_c) = 100/360, 100/24, 100/16 (capped at 5), unseen: the cap
    w = balanced_weights(np.array([90, 6, 4, 0]), max_weight=5.0)
    np.testing.assert_allclose(w, [100 / 360, 100 / 24, 5.0, 5.0])
    np.testing.assert_allclose(balanced_weights(np.array([0, 0])), [1.0, 1.0])


@pytest.fixture(scope="module")
def val(fake_root_400):
    return ClipDataset(fake_root_400, "val", CFG)


def test_batches_carry_the_cue_tables(val):
    """Fake dataset: car_ahead signals left, lit on even keyframes; truck_late brakes; ped's head at
    global yaw 1.0 with its body at pi/2 + the scene's yaw (val scene 1: pi/2), so 2.14 rad to the right."""
    frame0, frame1 = val[0].frames[0], val[1].frames[0]
    labels, cues, valid = frame0.gt_labels[0], frame0.gt_cues[0], frame0.gt_cues_valid[0]
    vehicles = (labels == 0) & frame0.gt_valid[0]
    peds = (labels == 1) & frame0.gt_valid[0]
    assert valid[vehicles][:, [INDICATOR, BRAKE]].all() and not valid[vehicles][:, HEAD].any()
    assert valid[peds][:, HEAD].all() and cues[peds][:, HEAD].tolist() == [2]
    assert sorted(cues[vehicles][:, INDICATOR].tolist()) == [0, 0, 1]  # car_ahead lit (k = 0), parked, car_gap
    assert (frame1.gt_cues[0][(frame1.gt_labels[0] == 0) & frame1.gt_valid[0]][:, INDICATOR] == 0).all()  # dark at k = 1
    flipped = val.builder.build(val.clips[0][0], flip=True)
    assert flipped.gt_cues[0][peds][:, HEAD].tolist() == [1]
    assert sorted(flipped.gt_cues[0][vehicles][:, INDICATOR].tolist()) == [0, 0, 2]


def test_class_counts_over_a_split(val):
    counts = cue_class_counts(val.reader, val.scene_names)
    # val: one scene of 6 keyframes; car_ahead lit on 3 of them; the pedestrian looks right on all 6
    assert counts[INDICATOR][1] == 3 and counts[INDICATOR][2:].sum() == 0
    assert counts[HEAD].tolist() == [0, 0, 6]
