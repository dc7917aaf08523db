"""Cross-checks against nuscenes-devkit on the same arrays / boxes (the devkit is a test dependency)."""

import numpy as np
import pytest

from vip3d.metrics.detection import (DIST_THRESHOLDS_M, BoxAttributes, DetectionSample, average_precision,
                                     true_positive_errors)
from vip3d.metrics.prediction import is_miss, min_ade_k, min_fde_k
from vip3d.metrics.tracking import TrackingFrame, interpolate_tracks, tracking_metrics

pred_metrics = pytest.importorskip("nuscenes.eval.prediction.metrics",
                                   reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")


def test_prediction_metrics_match_devkit_for_every_k():
    rng = np.random.default_rng(0)
    n, k_modes, t = 40, 6, 12
    pred = rng.normal(scale=3.0, size=(n, k_modes, t, 2)).cumsum(axis=2)
    gt = rng.normal(scale=3.0, size=(n, t, 2)).cumsum(axis=1)
    probs = rng.random((n, k_modes))
    probs[0] = 0.5  # ties in the mode probabilities
    for i in range(n):
        stacked_gt = pred_metrics.stack_ground_truth(gt[i], k_modes)
        ade = pred_metrics.min_ade_k(pred[i], stacked_gt, probs[i])[0]  # (K,): top-1 .. top-K
        fde = pred_metrics.min_fde_k(pred[i], stacked_gt, probs[i])[0]
        miss = pred_metrics.miss_rate_top_k(pred[i], stacked_gt, probs[i], 2.0)[0]
        for k in range(1, k_modes + 1):
            args = (pred[i:i + 1], gt[i:i + 1])
            kw = dict(k=k, mode_scores=probs[i:i + 1])
            assert min_ade_k(*args, **kw)[0] == pytest.approx(ade[k - 1], abs=1e-9)
            assert min_fde_k(*args, **kw)[0] == pytest.approx(fde[k - 1], abs=1e-9)
            assert is_miss(*args, definition="max_distance", **kw)[0] == float(miss[k - 1])


def _random_detection_samples(rng, num_samples=8):
    samples = []
    for _ in range(num_samples):
        gt = rng.uniform(-30, 30, size=(rng.integers(0, 8), 2))
        near = gt[rng.random(len(gt)) < 0.7] + rng.normal(scale=1.0, size=(0, 2)).sum() \
            if len(gt) else np.zeros((0, 2))
        near = near + rng.normal(scale=1.2, size=near.shape)
        far = rng.uniform(-30, 30, size=(rng.integers(0, 4), 2))
        pred = np.concatenate([near, far])
        scores = np.round(rng.random(len(pred)), 1)  # rounded: plenty of equal scores
        samples.append(DetectionSample(pred, scores, gt))
    return samples


def test_detection_ap_matches_devkit():
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.common.utils import center_distance
    from nuscenes.eval.detection.algo import accumulate, calc_ap
    from nuscenes.eval.detection.data_classes import DetectionBox

    rng = np.random.default_rng(1)
    for trial in range(5):
        samples = _random_detection_samples(rng)
        gt_boxes, pred_boxes = EvalBoxes(), EvalBoxes()
        for s_idx, s in enumerate(samples):
            tok = f"s{s_idx}"
            gt_boxes.add_boxes(tok, [DetectionBox(tok, (float(x), float(y), 0.0), (2.0, 4.0, 1.5), (1, 0, 0, 0),
                                                  detection_name="car") for x, y in s.gt_xy])
            pred_boxes.add_boxes(tok, [DetectionBox(tok, (float(x), float(y), 0.0), (2.0, 4.0, 1.5), (1, 0, 0, 0),
                                                    detection_name="car", detection_score=float(sc))
                                       for (x, y), sc in zip(s.pred_xy, s.pred_scores)])
        for d in DIST_THRESHOLDS_M:
            md = accumulate(gt_boxes, pred_boxes, "car", center_distance, d)
            expected = calc_ap(md, 0.1, 0.1)
            assert average_precision(samples, d) == pytest.approx(expected, abs=1e-12), (trial, d)


def test_true_positive_errors_match_devkit():
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.common.utils import center_distance
    from nuscenes.eval.detection.algo import accumulate, calc_tp
    from nuscenes.eval.detection.data_classes import DetectionBox

    def attributes(n):
        return BoxAttributes(rng.uniform(0.5, 5.0, size=(n, 3)), rng.uniform(-np.pi, np.pi, size=n),
                             rng.normal(scale=3.0, size=(n, 2)))

    def boxes(tok, xy, attr, scores=None):
        out = []
        for i, (x, y) in enumerate(xy):
            kw = {} if scores is None else {"detection_score": float(scores[i])}
            yaw = attr.yaw[i]
            out.append(DetectionBox(tok, (float(x), float(y), 0.0), tuple(attr.size_wlh[i]),
                                    (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))),
                                    velocity=tuple(attr.velocity[i]), detection_name="pedestrian", **kw))
        return out

    rng = np.random.default_rng(2)
    names = {"ATE": "trans_err", "ASE": "scale_err", "AOE": "orient_err", "AVE": "vel_err"}
    checked = 0
    for trial in range(8):
        samples = []
        gt_boxes, pred_boxes = EvalBoxes(), EvalBoxes()
        for s_idx, s in enumerate(_random_detection_samples(rng)):
            tok = f"s{s_idx}"
            s = DetectionSample(s.pred_xy, s.pred_scores, s.gt_xy, attributes(len(s.pred_xy)), attributes(len(s.gt_xy)))
            samples.append(s)
            gt_boxes.add_boxes(tok, boxes(tok, s.gt_xy, s.gt_attr))
            pred_boxes.add_boxes(tok, boxes(tok, s.pred_xy, s.pred_attr, s.pred_scores))
        md = accumulate(gt_boxes, pred_boxes, "pedestrian", center_distance, 2.0)
        ours = true_positive_errors(samples)
        for ours_name, devkit_name in names.items():
            assert ours[ours_name] == pytest.approx(calc_tp(md, 0.1, devkit_name), abs=1e-9), (trial, ours_name)
        checked += md.max_recall_ind > 10  # errors read off the curve, not the 1.0 of too little recall
    assert checked >= 6, checked


def _random_tracking_scenes(rng, num_scenes=3, num_frames=10):
    """Objects on straight lines; a noisy tracker with dropouts, id switches and false tracks."""
    scenes = []
    for _ in range(num_scenes):
        n_obj = int(rng.integers(2, 6))
        start = rng.uniform(-20, 20, size=(n_obj, 2))
        vel = rng.normal(scale=1.0, size=(n_obj, 2))
        track_of = np.arange(n_obj)
        next_id = n_obj
        score_of = {}
        frames = []
        for f in range(num_frames):
            gt_on = rng.random(n_obj) < 0.9
            gt_xy = start + f * vel
            pred_ids, pred_xy = [], []
            for o in np.flatnonzero(gt_on):
                if rng.random() < 0.1:  # identity switch
                    track_of[o] = next_id
                    next_id += 1
                if rng.random() < 0.85:
                    pred_ids.append(str(track_of[o]))
                    pred_xy.append(gt_xy[o] + rng.normal(scale=0.7, size=2))
            for _ in range(int(rng.integers(0, 2))):  # a short-lived false track
                pred_ids.append(str(next_id))
                next_id += 1
                pred_xy.append(rng.uniform(-25, 25, size=2))
            for tid in pred_ids:
                score_of.setdefault(tid, float(np.round(rng.random(), 2)))
            frames.append(TrackingFrame.build([f"g{o}" for o in np.flatnonzero(gt_on)], gt_xy[gt_on],
                                              pred_ids, np.array(pred_xy).reshape(-1, 2),
                                              [score_of[t] for t in pred_ids]))
        scenes.append(frames)
    return scenes


def _devkit_boxes(frames, gt: bool):
    from nuscenes.eval.tracking.data_classes import TrackingBox

    out = {}
    for k, f in enumerate(frames):
        ids, xy = (f.gt_ids, f.gt_xy) if gt else (f.pred_ids, f.pred_xy)
        scores = np.full(len(ids), -1.0) if gt else f.pred_scores
        out[k * 500_000] = [TrackingBox(str(k), (float(x), float(y), 0.0), (2.0, 4.0, 1.5), (1, 0, 0, 0),
                                        tracking_id=str(i), tracking_name="car", tracking_score=float(s))
                            for i, (x, y), s in zip(ids, xy, scores)]
    return out


def test_amota_matches_devkit_tracking_evaluation():
    pytest.importorskip("motmetrics", reason="the devkit's tracking evaluation needs motmetrics (1.4.0 works)")
    pytest.importorskip("pandas")
    from collections import defaultdict

    import nuscenes.eval.tracking.algo as algo
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.utils import center_distance
    from nuscenes.eval.tracking.loaders import interpolate_tracks as devkit_interpolate

    cfg = config_factory("tracking_nips_2019")  # also registers the tracking class names
    rng = np.random.default_rng(2)
    for trial in range(4):
        scenes = _random_tracking_scenes(rng)
        times = [k * 500_000 for k in range(len(scenes[0]))]
        gt_tracks, pred_tracks, mine = {}, {}, []
        for s_idx, frames in enumerate(scenes):
            gt_tracks[f"sc{s_idx}"] = devkit_interpolate(defaultdict(list, _devkit_boxes(frames, True)))
            pred_tracks[f"sc{s_idx}"] = devkit_interpolate(defaultdict(list, _devkit_boxes(frames, False)))
            mine.append(interpolate_tracks(frames, times))
        ev = algo.TrackingEvaluation(gt_tracks, pred_tracks, "car", center_distance, cfg.dist_th_tp,
                                     cfg.min_recall, 40, cfg.metric_worst, verbose=False)
        md = ev.accumulate()
        ours = tracking_metrics(mine)
        motar = np.array(md.motar, dtype=float)
        np.testing.assert_allclose(ours.motar_per_level, motar, atol=1e-12, equal_nan=True)
        amota = float(np.mean(np.where(np.isnan(motar), 0.0, motar)))
        motp = np.array(md.motp, dtype=float)
        amotp = float(np.mean(np.where(np.isnan(motp), 2.0, motp)))
        assert ours.amota == pytest.approx(amota, abs=1e-12), trial
        assert ours.amotp == pytest.approx(amotp, abs=1e-12), trial
        best = int(np.nanargmax(np.array(md.mota, dtype=float)))
        assert ours.ids == md.ids[best], trial
        assert ours.mota == pytest.approx(md.mota[best]), trial
