"""HD map export: arcline paths by hand, and nuscenes-devkit's NuScenesMap reading our towns
(with only its city-name check lifted)."""
import dataclasses
import json

import numpy as np
import pytest
from highway_env.road.lane import CircularLane, StraightLane

from simscenes.config import MINI
from simscenes.hdmap import arcline_path, town_to_hd_map
from simscenes.scene import simulate_scene
from simscenes.town import build_town

map_api = pytest.importorskip("nuscenes.map_expansion.map_api",
                              reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")
arcline_utils = pytest.importorskip("nuscenes.map_expansion.arcline_path_utils",
                                    reason="nuscenes-devkit: scripts/setup.sh installs it (not .[test]: numpy<2 pin)")


def test_arcline_straight_and_arc():
    rec = arcline_path(StraightLane((0.0, 0.0), (10.0, 0.0)))
    assert rec["shape"] == "LSR" and rec["segment_length"] == [0.0, 10.0, 0.0]
    assert rec["start_pose"] == [0.0, 0.0, 0.0] and rec["end_pose"] == [10.0, 0.0, 0.0]
    left = arcline_path(CircularLane((0.0, 0.0), 10.0, 0.0, np.pi / 2, clockwise=True))  # phase up: CCW
    assert left["shape"] == "LSL" and left["radius"] == 10.0
    assert left["segment_length"] == pytest.approx([5 * np.pi, 0.0, 0.0])
    end = arcline_utils.pose_at_length(left, 5 * np.pi)
    np.testing.assert_allclose(end, [0.0, 10.0, -np.pi], atol=1e-9)  # principal value of pi
    right = arcline_path(CircularLane((0.0, 0.0), 10.0, 0.0, -np.pi / 2, clockwise=False))
    assert right["shape"] == "RSR"
    np.testing.assert_allclose(arcline_utils.pose_at_length(right, 5 * np.pi), [0.0, -10.0, -np.pi], atol=1e-9)


@pytest.mark.parametrize("kind", ["intersection", "tjunction", "roundabout", "arterial"])
def test_devkit_reads_the_map(kind, tmp_path):
    town = build_town(kind, 3, f"simtown-{kind}-0")
    (tmp_path / "maps" / "expansion").mkdir(parents=True)
    (tmp_path / "maps" / "expansion" / f"{town.name}.json").write_text(json.dumps(town_to_hd_map(town)))
    from simscenes.export.devkit_compat import open_map

    nmap = open_map(tmp_path, town.name)  # the city-name check lifted for this one call
    assert town.name not in map_api.locations
    ours = [i for i in town.lanes.values() if i.role != "junction"] + \
           [i for i in town.lanes.values() if i.role == "junction"]
    records = nmap.lane + nmap.lane_connector
    assert len(records) == len(ours)
    disc = nmap.discretize_lanes([r["token"] for r in records], 0.5)
    for info, rec in zip(ours, records):
        pts = np.array(disc[rec["token"]])
        lat = [abs(info.lane.local_coordinates(p[:2])[1]) for p in pts]
        assert max(lat) < 1e-6  # discretised points lie on our lane centre
        assert np.linalg.norm(pts[-1, :2] - info.lane.position(info.length, 0.0)) < 1e-6
    # connectivity: a junction lane is entered from its approach lane
    if kind != "arterial":
        approach = next(r for r, i in zip(records, ours) if i.role == "approach")
        assert nmap.get_outgoing_lane_ids(approach["token"])
    rec = simulate_scene(dataclasses.replace(MINI, num_keyframes=8, tail_s=0.0), town, 11)
    kf = rec.keyframes[7]
    tok_of = {id(i): r["token"] for i, r in zip(ours, records)}
    for a in kf.agents:
        if a.category.startswith("vehicle") and a.attribute != "vehicle.parked":
            tok = nmap.get_closest_lane(a.translation[0], a.translation[1], radius=3)
            assert tok != ""
            lane = next(i for i in ours if tok_of[id(i)] == tok)
            assert abs(lane.lane.local_coordinates(a.translation[:2])[1]) < lane.width / 2 + 0.5
