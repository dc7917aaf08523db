"""CLEAR-MOT accumulation and AMOTA/AMOTP on hand-built tracks with known answers."""
import numpy as np
import pytest

from vip3d.metrics.tracking import (ClearMotAccumulator, TrackingFrame, accumulate, average_track_scores,
                                    interpolate_tracks, recall_thresholds, tracking_metrics)


def F(gt_ids, gt_x, pred_ids, pred_x, scores):
    """A frame with everything on the x axis."""
    return TrackingFrame.build(gt_ids, [[x, 0.0] for x in gt_x], pred_ids, [[x, 0.0] for x in pred_x], scores)


def test_swapped_ids_are_two_switches():
    frames = [F(["a", "b"], [0.0, 10.0], ["1", "2"], [0.1, 10.2], [0.9, 0.9]),
              F(["a", "b"], [1.0, 11.0], ["2", "3"], [1.1, 11.0], [0.9, 0.9])]
    c = accumulate([frames])
    assert (c.num_objects, c.num_matches, c.num_switches, c.num_misses, c.num_false_positives) == (4, 2, 2, 0, 0)
    assert c.mota == pytest.approx(0.5)
    assert c.motp == pytest.approx((0.1 + 0.2 + 0.1 + 0.0) / 4)
    assert c.recall == pytest.approx(1.0)


def test_established_match_is_kept_over_a_closer_newcomer():
    frames = [F(["a"], [0.0], ["1"], [0.5], [0.9]),
              F(["a"], [0.0], ["1", "2"], [1.5, 0.1], [0.9, 0.9])]
    c = accumulate([frames])
    assert (c.num_matches, c.num_switches, c.num_false_positives) == (2, 0, 1)
    assert c.distance_sum_m == pytest.approx(2.0)


def test_distance_threshold_is_strict():
    c = accumulate([[F(["a"], [0.0], ["1"], [2.0], [0.9])]])
    assert (c.num_matches, c.num_misses, c.num_false_positives) == (0, 1, 1)


def test_switch_is_remembered_across_frames_without_the_object():
    frames = [F(["a"], [0.0], ["1"], [0.0], [0.9]),
              F([], [], [], [], []),
              F(["a"], [0.0], ["2"], [0.0], [0.9])]
    c = accumulate([frames])
    assert (c.num_matches, c.num_switches) == (1, 1)
    # ... but not across scenes: each scene has its own accumulator
    c = accumulate([frames[:1], frames[2:]])
    assert (c.num_matches, c.num_switches) == (2, 0)


def test_accumulator_bipartite_on_the_unmatched_rest():
    acc = ClearMotAccumulator()
    acc.update(np.array(["a", "b"], object), np.array(["1", "2"], object),
               np.array([[1.0, 1.9], [1.5, np.nan]]))
    assert (acc.counts.num_matches, acc.counts.num_misses) == (2, 0)  # a-2 and b-1, not a-1 alone
    assert acc.last_match == {"a": "2", "b": "1"}


def test_perfect_tracker():
    frames = [F(["a"], [0.0], ["1"], [0.5], [0.9]), F(["a"], [1.0], ["1"], [1.5], [0.9])]
    r = tracking_metrics([frames])
    assert r.amota == pytest.approx(1.0)
    assert r.amotp == pytest.approx(0.5)
    assert (r.ids, r.mota, r.recall) == (0.0, 1.0, 1.0)


def test_half_recall_amota_and_amotp():
    # GT seen twice, tracked only in the first frame: TP scores [0.9], recall 0.5 at best. The 18 recall
    # levels 0.1 + i * 0.9 / 39 <= 0.5 (i = 0..17) have threshold 0.9 and MOTAR
    # 1 - (FN 1 + IDS 0 + FP 0 - 0.5 * 2) / (0.5 * 2) = 1; the other 22 are unreached (MOTAR 0, MOTP 2).
    frames = [F(["a"], [0.0], ["1"], [0.5], [0.9]), F(["a"], [0.0], [], [], [])]
    r = tracking_metrics([frames])
    assert r.amota == pytest.approx(18 / 40)
    assert r.amotp == pytest.approx((18 * 0.5 + 22 * 2.0) / 40)
    assert np.isnan(r.motar_per_level[:22]).all() and (r.motar_per_level[22:] == 1.0).all()


def test_recall_thresholds_interpolate_tp_scores():
    thr, rec = recall_thresholds([0.9, 0.5], num_gt=2, num_thresholds=3, min_recall=0.5)
    # levels 0.5, 0.75, 1.0 -> scores 0.9, 0.7, 0.5; returned highest recall first
    assert rec.tolist() == [1.0, 0.75, 0.5]
    assert thr == pytest.approx([0.5, 0.7, 0.9])


def test_empty_predictions_and_no_gt():
    r = tracking_metrics([[F(["a"], [0.0], [], [], [])]])
    assert r.amota == 0.0 and r.amotp == 2.0
    assert np.isnan(r.ids)  # no threshold reached: IDS unknown, like the devkit
    r = tracking_metrics([[F([], [], ["1"], [0.0], [0.9])]])  # all false positives, no GT
    assert np.isnan(r.amota)


def test_false_positives_lower_motar():
    # one GT tracked in both frames plus a false-positive track with a lower score: at the lowest
    # threshold MOTAR = 1 - (0 + 0 + 2 - 0) / 2 = 0, at thresholds above 0.3 it is 1
    frames = [F(["a"], [0.0], ["1", "9"], [0.0, 20.0], [0.9, 0.3]),
              F(["a"], [0.0], ["1", "9"], [0.0, 20.0], [0.8, 0.3])]
    r = tracking_metrics([average_track_scores(frames)])
    assert r.amota == pytest.approx(1.0)  # every threshold is >= 0.85 > 0.3: the FP track is cut
    c = accumulate([frames], score_threshold=0.0)
    assert c.motar == 0.0


def test_average_track_scores():
    frames = [F([], [], ["1"], [0.0], [0.9]), F([], [], ["1", "2"], [0.0, 5.0], [0.5, 0.4])]
    out = average_track_scores(frames)
    assert out[0].pred_scores == pytest.approx([0.7])
    assert out[1].pred_scores == pytest.approx([0.7, 0.4])


def test_interpolate_tracks_uses_the_devkit_weights():
    frames = [F(["a"], [0.0], ["1"], [0.0], [0.8]), F([], [], [], [], []), F(["a"], [2.0], ["1"], [4.0], [0.4])]
    out = interpolate_tracks(frames, [0, 250_000, 1_000_000])
    # right weight = (t1 - t) / (t1 - t0) = 0.75 as in nuscenes.eval.tracking.loaders
    assert out[1].gt_xy.tolist() == [[1.5, 0.0]]
    assert out[1].pred_xy.tolist() == [[3.0, 0.0]]
    assert out[1].pred_scores == pytest.approx([0.5])
    assert out[0].gt_xy.tolist() == [[0.0, 0.0]] and len(out[2].gt_ids) == 1


def test_tie_two_hypotheses_at_the_same_distance():
    # one GT, two hypotheses 1 m to either side: one MATCH, one FP; the match then sticks to its track
    frames = [F(["a"], [0.0], ["1", "2"], [-1.0, 1.0], [0.9, 0.9]),
              F(["a"], [0.0], ["1", "2"], [-1.0, 1.0], [0.9, 0.9])]
    c = accumulate([frames])
    assert (c.num_matches, c.num_false_positives, c.num_switches) == (2, 2, 0)
    r = tracking_metrics([frames])  # equal scores: every recall level shares one threshold
    assert r.amota == pytest.approx(0.0)  # MOTAR = max(0, 1 - (0 + 0 + 2 - 0) / 2) = 0
    assert r.mota == 0.0 and r.ids == 0.0


def test_on_agent_by_track_age_by_hand():
    from vip3d.metrics.tracking import on_agent_by_track_age
    gt = [[0.0, 0.0], [10.0, 0.0]]
    f = TrackingFrame.build
    frames = [
        f(["x", "y"], gt, ["a"], [[0.5, 0.0]], [0.9]),            # a age 0, on x
        f(["x", "y"], gt, ["a"], [[1.9, 0.0]], [0.9]),            # a age 1, 1.9 m from x: on
        f(["x", "y"], gt, ["a", "b"], [[5.0, 0.0], [10.0, 1.0]], [0.9, 0.8]),  # a age 2 off (5 m); b age 0 on
        f([], [], ["a", "b"], [[0.0, 0.0], [10.0, 0.0]], [0.9, 0.8]),  # no GT: a age 3, b age 1, both off
        f(["x"], [[0.0, 0.0]], [], [], []),                        # no boxes
    ]
    other_scene = [f(["x"], [[0.0, 0.0]], ["a"], [[0.0, 0.0]], [0.5])]  # a new scene: "a" is young again
    table = on_agent_by_track_age([frames, other_scene])
    assert list(table) == ["0", "1-2", "3-9", "10+"]
    assert table["0"] == {"boxes": 3, "on_agent": 1.0}
    assert table["1-2"]["boxes"] == 3 and abs(table["1-2"]["on_agent"] - 1 / 3) < 1e-12
    assert table["3-9"] == {"boxes": 1, "on_agent": 0.0}
    assert table["10+"]["boxes"] == 0 and np.isnan(table["10+"]["on_agent"])
    assert on_agent_by_track_age([frames], within_m=6.0)["1-2"]["on_agent"] == 2 / 3  # a at 5 m now counts
