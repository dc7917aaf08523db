"""Simulated scenes: the SceneRecord contract, no overlaps, handedness, cue timing, determinism."""
import dataclasses

import numpy as np
import pytest

from renderers.types import AgentKind
from simscenes.agents.pedestrians import kerb_path
from simscenes.config import DEFAULT
from simscenes.cues import TurnSignal
from simscenes.scene import _simulate_once, find_overlaps, simulate_scene
from simscenes.town import build_town

CFG = dataclasses.replace(DEFAULT, cue_noise=0.0)
KINDS = ("intersection", "tjunction", "roundabout", "arterial")
VEHICLES = (AgentKind.CAR, AgentKind.TRUCK, AgentKind.BUS)


@pytest.fixture(scope="module", params=KINDS)
def scene(request):
    town = build_town(request.param, 21)
    rec, overlaps = _simulate_once(CFG, town, 7, 0, "scene-test")
    return town, rec, overlaps


def _tracks(rec):
    out = {}
    for k, kf in enumerate(rec.keyframes):
        for a in kf.agents:
            out.setdefault(a.instance_id, []).append((k, a))
    return out


def test_record_contract(scene):
    town, rec, _ = scene
    assert rec.town_name == town.name and len(rec.keyframes) == 40
    ts = [kf.timestamp_us for kf in rec.keyframes]
    assert all(b - a == 500_000 for a, b in zip(ts, ts[1:]))
    for kf in rec.keyframes:
        assert kf.T_global_ego.shape == (4, 4) and kf.T_global_ego[2, 3] == 0.0
        ids = [a.instance_id for a in kf.agents]
        assert len(ids) == len(set(ids)) and min(ids) >= 1
        for a in kf.agents:
            assert a.translation[2] == pytest.approx(a.size_wlh[2] / 2)
            assert a.visual.instance_id == a.instance_id and a.visual.kind is a.kind
            np.testing.assert_array_equal(a.visual.translation, a.translation)
            if a.kind in VEHICLES:
                assert a.attribute in ("vehicle.moving", "vehicle.stopped")
            elif a.kind is AgentKind.PEDESTRIAN:
                assert a.category == "human.pedestrian.adult"
                assert a.attribute in ("pedestrian.moving", "pedestrian.standing")
                assert a.cue.head_yaw == pytest.approx(a.yaw + a.visual.head_yaw)
            elif a.kind is AgentKind.PARKED_CAR:
                assert (a.category, a.attribute) == ("vehicle.car", "vehicle.parked")
    for iid, intent in rec.intents.items():
        assert intent.intent in ("straight", "left", "right", "lane_change_left", "lane_change_right", "cross",
                                 "wait", "parked", "static")
    assert sum(len(kf.agents) for kf in rec.keyframes) / 40 >= 15


def test_no_box_overlaps(scene):
    _town, rec, overlaps = scene
    assert overlaps == [] and find_overlaps(rec) == []


def test_right_turns_have_negative_yaw_rate(scene):
    town, rec, _ = scene
    if town.kind == "arterial":
        assert not any(it.intent in ("left", "right") for it in rec.intents.values())
        pytest.skip("the arterial has no turning routes (its lane changes are MOBIL's, not routes)")
    seen = 0
    for iid, tr in _tracks(rec).items():
        intent = rec.intents[iid]
        if intent.intent not in ("left", "right") or intent.manoeuvre_start_us is None:
            continue
        yaws = np.unwrap([a.yaw for _, a in tr])
        turn = yaws[-1] - yaws[0]
        if abs(turn) < np.radians(60):  # left the scene before finishing its turn
            continue
        seen += 1  # the roundabout too: a completed exit's net heading change has the turn's sign
        assert np.sign(turn) == (-1 if intent.intent == "right" else 1), (iid, intent.intent, np.degrees(turn))
    assert seen >= 1, "no agent finished a turn: nothing was checked"


def test_indicator_on_before_the_manoeuvre(scene):
    _town, rec, _ = scene
    checked = 0
    for iid, tr in _tracks(rec).items():
        it = rec.intents[iid]
        if it.intent not in ("left", "right", "lane_change_left", "lane_change_right") or it.manoeuvre_start_us is None:
            continue
        side = TurnSignal.LEFT if "left" in it.intent else TurnSignal.RIGHT
        for _k, a in tr:
            dt = (it.manoeuvre_start_us - rec.keyframes[_k].timestamp_us) / 1e6
            if 0 < dt <= 3.0:
                assert a.cue.turn_signal is side and a.cue.ambiguous
                checked += 1
            elif dt > 3.0:
                assert a.cue.turn_signal is TurnSignal.OFF and not a.cue.indicator_lit
            lamps = a.visual.lamps
            assert (lamps.left_indicator_lit, lamps.right_indicator_lit) == (
                a.cue.indicator_lit and side is TurnSignal.LEFT and a.cue.turn_signal is side,
                a.cue.indicator_lit and side is TurnSignal.RIGHT and a.cue.turn_signal is side)
        assert it.signalled
    assert checked > 0


def test_brake_lights_when_stopped(scene):
    town, rec, _ = scene
    stopped = 0
    for tr in _tracks(rec).values():
        for _k, a in tr:
            if a.kind in VEHICLES and np.linalg.norm(a.velocity) < 0.05:
                assert a.cue.brake and a.visual.lamps.brake_lit
                stopped += 1
    if town.kind == "arterial" and stopped == 0:
        pytest.skip("no vehicle stops on the arterial (no junction to yield at): nothing to check")
    assert stopped > 0, "no vehicle stopped: nothing was checked"


def test_pedestrian_head_at_the_kerb(scene):
    town, rec, _ = scene
    spots = np.array([kerb_path(cw, side, 0.0, 0.0)[0][2] for cw in town.crosswalks for side in (0, 1)])
    n = 0
    for iid, tr in _tracks(rec).items():
        it = rec.intents[iid]
        if it.intent not in ("cross", "wait"):
            continue
        for _k, a in tr:
            at_kerb = np.min(np.linalg.norm(spots - a.translation[:2], axis=1)) < 1e-6
            if at_kerb and a.cue.ambiguous and _k > 0:  # dwelling at the kerb before the decision
                rel = abs(a.visual.head_yaw)
                if it.intent == "cross":
                    assert rel <= CFG.cues.head_yaw_jitter_rad + 1e-9
                else:
                    assert abs(rel - CFG.cues.wait_head_yaw_rad) <= CFG.cues.head_yaw_jitter_rad + 1e-9
                n += 1
    assert n > 0


def test_deterministic():
    town = build_town("intersection", 21)
    cfg = dataclasses.replace(CFG, num_keyframes=12)
    a, b = simulate_scene(cfg, town, 3), simulate_scene(cfg, town, 3)
    for ka, kb in zip(a.keyframes, b.keyframes):
        np.testing.assert_array_equal(ka.T_global_ego, kb.T_global_ego)
        assert [x.instance_id for x in ka.agents] == [x.instance_id for x in kb.agents]
        for x, y in zip(ka.agents, kb.agents):
            np.testing.assert_array_equal(x.translation, y.translation)
            np.testing.assert_array_equal(x.velocity, y.velocity)
            assert x.yaw == y.yaw and x.cue == y.cue and x.visual.lamps == y.visual.lamps
    assert a.intents == b.intents
    c = simulate_scene(cfg, town, 4)
    assert not np.array_equal(c.keyframes[5].T_global_ego, a.keyframes[5].T_global_ego)


def test_cue_noise_one_makes_every_cue_lie():
    town = build_town("intersection", 21)
    rec = simulate_scene(dataclasses.replace(CFG, cue_noise=1.0, num_vehicles=12), town, 9)
    moving = {i: r for i, r in rec.intents.items() if r.intent not in ("parked", "static")}
    assert moving and all(r.noisy for r in moving.values())
    for i, r in moving.items():
        if r.intent in ("left", "right") and r.manoeuvre_start_us is not None:
            assert not r.signalled  # turns unsignalled
        if r.intent == "straight" and r.manoeuvre_start_us is not None:
            assert r.signalled  # signals, then goes straight
