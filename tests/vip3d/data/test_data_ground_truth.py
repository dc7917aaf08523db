"""GroundTruth: global boxes, global futures and the SimScenes cue fields per sample."""
import numpy as np
import pytest
from fake_nuscenes import make_fake_nuscenes

from vip3d.data.ground_truth import GroundTruth


def test_agents_global_frame_with_cues(fake_root):
    gt = GroundTruth(fake_root)
    assert gt.has_cues
    assert gt.sample_tokens("val") == [f"sample_1_{k}" for k in range(6)]
    assert gt.scene_of("sample_1_3") == "scene-0001"
    agents = {a.instance_token: a for a in gt.agents("sample_0_2")}
    assert set(agents) == {"inst_0_car_ahead", "inst_0_truck_late", "inst_0_ped", "inst_0_parked"}
    car = agents["inst_0_car_ahead"]
    np.testing.assert_allclose(car.translation, [614.0, 1200.0, 0.8])
    np.testing.assert_allclose(car.future_xy[:3], [[616, 1200], [618, 1200], [620, 1200]])
    assert car.future_valid.tolist() == [True] * 3 + [False] * 9
    assert car.cue == {"turn_signal": "left", "indicator_lit": True, "brake": False, "head_yaw": None,
                       "intent": "left", "ambiguous": False}
    assert agents["inst_0_ped"].cue["head_yaw"] == pytest.approx(1.0)
    assert gt.agents("sample_0_1")[0].ambiguous is True
    assert car.intent is None  # the fake has no simscenes_intents.json


def test_without_cues(tmp_path):
    gt = GroundTruth(make_fake_nuscenes(tmp_path / "ds", num_scenes=1, num_samples=2, cues=False))
    assert not gt.has_cues
    assert all(a.cue is None and a.ambiguous is None for a in gt.agents("sample_0_0"))
