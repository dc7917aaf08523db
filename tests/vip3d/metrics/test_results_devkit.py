"""Results files in the nuScenes submission format: the devkit's own loaders read every record, and
a file with the devkit's finer class names reads back as ViP3D's two classes."""
import json

import numpy as np
import pytest

from vip3d.metrics.results_file import (ResultsFile, SamplePredictions, attribute_of, load_results,
                                        save_results)

loaders = pytest.importorskip("nuscenes.eval.common.loaders",
                              reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")


def _predictions() -> SamplePredictions:
    """A moving car, a parked car, a walking and a standing pedestrian (speeds 5, 0.1, 1.4, 0 m/s)."""
    ids = np.empty(4, dtype=object)
    ids[:] = ["1", "2", "3", "4"]
    return SamplePredictions(
        translation=np.array([[10.0, 2.0, 0.8], [20.0, -3.0, 0.8], [5.0, 5.0, 0.9], [6.0, 5.0, 0.9]]),
        size_wlh=np.array([[1.9, 4.5, 1.6], [1.9, 4.5, 1.6], [0.6, 0.6, 1.8], [0.6, 0.6, 1.8]]),
        rotation=np.tile([1.0, 0.0, 0.0, 0.0], (4, 1)),
        velocity=np.array([[3.0, 4.0], [0.1, 0.0], [0.0, 1.4], [0.0, 0.0]]),
        labels=np.array([0, 0, 1, 1]), scores=np.array([0.9, 0.8, 0.7, 0.6]), tracking_ids=ids,
        tracking_scores=np.array([0.9, 0.8, 0.7, 0.6]),
        trajectories=np.zeros((4, 2, 3, 2)), trajectory_scores=np.full((4, 2), 0.5))


def test_devkit_loads_every_record_as_detection_and_tracking_boxes(tmp_path):
    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.tracking.data_classes import TrackingBox

    config_factory("tracking_nips_2019")  # as the devkit's TrackingEval does: sets its tracking names
    path = tmp_path / "results.json"
    save_results(path, ResultsFile({"method": "test"}, {"tok_a": _predictions(), "tok_b": SamplePredictions.empty()}))
    det, meta = loaders.load_prediction(str(path), 500, DetectionBox)
    track, _ = loaders.load_prediction(str(path), 500, TrackingBox)
    assert meta == {"method": "test"} and det.sample_tokens == ["tok_a", "tok_b"]
    boxes = det["tok_a"]
    assert [b.detection_name for b in boxes] == ["car", "car", "pedestrian", "pedestrian"]
    assert [b.attribute_name for b in boxes] == ["vehicle.moving", "vehicle.stopped", "pedestrian.moving",
                                                 "pedestrian.standing"]
    assert boxes[0].velocity == (3.0, 4.0) and boxes[2].detection_score == 0.7 and det["tok_b"] == []
    assert [(b.tracking_id, b.tracking_name, b.tracking_score) for b in track["tok_a"]] == [
        ("1", "car", 0.9), ("2", "car", 0.8), ("3", "pedestrian", 0.7), ("4", "pedestrian", 0.6)]
    record = json.loads(path.read_text())["results"]["tok_a"][0]
    assert np.array(record["trajectories"]).shape == (2, 3, 2) and record["trajectory_scores"] == [0.5, 0.5]


def test_finer_nuscenes_names_are_grouped_and_cones_skipped(tmp_path):
    path = tmp_path / "results.json"
    save_results(path, ResultsFile({}, {"tok": _predictions()}))
    data = json.loads(path.read_text())
    recs = data["results"]["tok"]
    for rec, name in zip(recs, ["truck", "bicycle", "pedestrian", "barrier"]):
        rec["detection_name"] = rec["tracking_name"] = name
    recs.append(dict(recs[0], detection_name="vehicle"))  # a results file from before the nuScenes names
    path.write_text(json.dumps(data))
    back = load_results(path).samples["tok"]
    assert back.labels.tolist() == [0, 0, 1, 0] and back.tracking_ids.tolist() == ["1", "2", "3", "1"]


def test_attribute_from_speed_by_hand():
    assert attribute_of(0, np.array([0.12, 0.16])) == "vehicle.stopped"  # 0.2 m/s: not faster than 0.2
    assert attribute_of(0, np.array([0.0, 0.21])) == "vehicle.moving"
    assert attribute_of(1, np.array([0.0, 0.0])) == "pedestrian.standing"
