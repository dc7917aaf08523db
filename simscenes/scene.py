"""One scene, simulated and recorded: the SceneRecord contract between the world and the writer.

`simulate_scene(cfg, town, seed)` runs the world at 10 Hz, keeps every 5th step as a keyframe, derives
the cues and checks that no two boxes (the ego's included) overlap at any keyframe; a scene that
overlaps is re-simulated from a derived seed (up to cfg.max_attempts times).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from renderers.types import AgentKind, AgentVisual, LampState, StaticWorld
from simscenes.agents.geometry import boxes_overlap
from simscenes.agents.pedestrians import Pedestrian
from simscenes.agents.population import (StaticAgent, draw_vehicle, initial_vehicles, pedestrians,
                                         static_agents)
from simscenes.agents.vehicles import CATEGORY, Vehicle, desired_speed
from simscenes.agents.world import World
from simscenes.config import WorldConfig
from simscenes.cues import CueState, TurnSignal, lamp_sides, pedestrian_head_rel, signal_window, vehicle_cues
from simscenes.town import Town, build_town

BASE_TIMESTAMP_US = 1_700_000_000_000_000
REAR_AXLE_BEHIND_CENTRE_M = 1.4  # nuScenes' ego origin is on the ground under the rear axle


@dataclass(frozen=True)
class IntentRecord:
    """What an agent meant to do and how its cue behaved (one per instance).

    Attributes:
        intent: "straight", "left", "right", "lane_change_left", "lane_change_right", "cross", "wait",
            "parked" or "static".
        signalled: a cue announcing the intent was shown (indicator; for pedestrians the head at the kerb).
        noisy: the cue lied (signal then straight, unsignalled turn, head the wrong way).
        manoeuvre_start_us: when the manoeuvre started (for "straight" and "wait": when the intent
            became readable from motion, i.e. the choice was taken); None if not within the simulation.
    """

    intent: str
    signalled: bool
    noisy: bool
    manoeuvre_start_us: int | None


@dataclass
class AgentState:
    """One annotated agent at one keyframe (global frame; box centre z = height / 2)."""

    instance_id: int
    kind: AgentKind
    category: str
    attribute: str
    translation: np.ndarray
    size_wlh: np.ndarray
    yaw: float
    velocity: np.ndarray
    visual: AgentVisual
    cue: CueState


@dataclass
class Keyframe:
    """One keyframe: time, ego pose (4, 4) sensor-rig origin in the global frame, ego velocity (2,)."""

    timestamp_us: int
    T_global_ego: np.ndarray
    ego_velocity: np.ndarray
    agents: list[AgentState] = field(default_factory=list)


@dataclass
class SceneRecord:
    """A simulated scene: what the writer needs to render and write it."""

    name: str
    town_name: str
    seed: int
    static_world: StaticWorld
    keyframes: list[Keyframe]
    intents: dict[int, IntentRecord]


@lru_cache(maxsize=16)
def _cached_town(kind: str, seed: int, name: str) -> Town:
    return build_town(kind, seed, name)


def town_for_scene(cfg: WorldConfig, dataset_seed: int, index: int) -> Town:
    """The town scene `index` of a dataset plays in: kinds in turn, `towns_per_kind` towns of each."""
    kinds = cfg.town_kinds
    kind_i = index % len(kinds)
    town_i = (index // len(kinds)) % cfg.towns_per_kind
    return dataset_town(cfg, dataset_seed, kind_i, town_i)


def dataset_town(cfg: WorldConfig, dataset_seed: int, kind_i: int, town_i: int) -> Town:
    """Town `town_i` of kind `cfg.town_kinds[kind_i]` in the datasets made with `dataset_seed`."""
    kind = cfg.town_kinds[kind_i]
    seed = int(np.random.SeedSequence([dataset_seed, kind_i, town_i, 3]).generate_state(1)[0])
    return _cached_town(kind, seed, f"simtown-{kind}-{town_i}")


def simulate_scene(cfg: WorldConfig, town: Town, seed: int, name: str | None = None) -> SceneRecord:
    """Simulate one scene in `town` from `seed` (same seed -> identical record)."""
    last = None
    for attempt in range(cfg.max_attempts):
        rec, overlaps = _simulate_once(cfg, town, seed, attempt, name or f"scene-seed{seed}")
        if not overlaps:
            return rec
        last = overlaps
    raise RuntimeError(f"scene seed {seed} in {town.name}: boxes overlap after {cfg.max_attempts} attempts "
                       f"(first: keyframe {last[0][0]}, instances {last[0][1]} and {last[0][2]})")


def _simulate_once(cfg: WorldConfig, town: Town, seed: int, attempt: int, name: str):
    world, statics = build_world(cfg, town, seed, attempt)
    dt = cfg.sim_dt_s
    spk = cfg.steps_per_keyframe
    n_steps = (cfg.num_keyframes - 1) * spk + int(round(cfg.tail_s / dt))
    for step in range(n_steps + 1):
        t = step * dt
        world.record(t)
        if step < n_steps:
            world.step(t, dt)
    return _to_record(cfg, town, seed, name, world, statics)


def build_world(cfg: WorldConfig, town: Town, seed: int, attempt: int = 0) -> tuple[World, list[StaticAgent]]:
    """The scene's world at t = 0 (ego, vehicles, pedestrians) and its static agents, from `seed`."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, attempt]))
    entries = town.entry_lanes
    ego = None
    while ego is None:
        entry = entries[int(rng.integers(len(entries)))]
        ego, _ = draw_vehicle(rng, cfg, town, 0, entry, None, 0.0, is_ego=True)
        r = ego.route
        ref = r.stop_s if r.stop_s is not None else r.length * 0.3
        ego.s = float(ref - ego.length / 2 - rng.uniform(6.0, 35.0))
        if ego.s < ego.length:
            ego = None
            continue
        ego.lc_plan_t_s = None  # the ego keeps its lane
        ego.intent = r.intent
        ego.v = desired_speed(ego)
    vehicles = initial_vehicles(rng, cfg, town, 1, [ego])
    peds = pedestrians(rng, cfg, town, 1 + len(vehicles))
    statics = static_agents(rng, cfg, town, 1 + len(vehicles) + len(peds))
    next_iid = 1 + len(vehicles) + len(peds) + len(statics) + 1000
    return World(cfg, town, rng, ego, vehicles, peds, next_iid), statics


def _to_record(cfg, town, seed, name, world: World, statics):
    dt, spk, nk = cfg.sim_dt_s, cfg.steps_per_keyframe, cfg.num_keyframes
    base = scene_start_us(seed)
    kf_steps = np.arange(nk) * spk
    kf_t = kf_steps * dt
    keyframes = [Keyframe(int(base + round(t * 1e6)), np.eye(4), np.zeros(2)) for t in kf_t]
    intents: dict[int, IntentRecord] = {}

    def us(t):
        return None if t is None else int(base + round(t * 1e6))

    all_vehicles = sorted(world.vehicles + world.finished, key=lambda v: v.iid)
    for v in all_vehicles:
        h = np.array([row[:8] for row in v.hist], dtype=float)  # (T, 8) t x y yaw v a s lat
        first = world.first_step[v.iid]
        idx = kf_steps - first
        ok = (idx >= 0) & (idx < len(h))
        vel = _velocities(h[:, 1:3], dt)
        if v.is_ego:
            for k in range(nk):
                row = h[idx[k]]
                keyframes[k].T_global_ego = ego_pose(row[1:3], row[3])
                keyframes[k].ego_velocity = vel[idx[k]].copy()
            continue
        if not ok.any():
            continue
        ex = world.extras[v.iid]
        amb_kind = v.route.decision_s is not None or v.lc_plan_t_s is not None
        if v.decision_t_s is None and v.route.decision_s is not None and h[0, 6] >= v.route.decision_s:
            amb_kind = False  # entered the scene past its decision point
        cues = vehicle_cues(kf_t[ok], h[idx[ok], 5], h[idx[ok], 4], v.intent, v.noisy, v.decision_t_s,
                            v.manoeuvre_end_t_s, amb_kind, cfg.cues, ex.phase, ex.fake_side)
        side, _, _ = signal_window(v.intent, v.noisy, v.decision_t_s, v.manoeuvre_end_t_s, cfg.cues.signal_lead_s,
                                   ex.fake_side)
        intents[v.iid] = IntentRecord(v.intent, side is not TurnSignal.OFF, v.noisy, us(v.decision_t_s))
        for cue, k in zip(cues, np.flatnonzero(ok)):
            row = h[idx[k]]
            keyframes[k].agents.append(vehicle_state(cfg, v, row[1:3], float(row[3]), float(row[4]),
                                                     vel[idx[k]], cue))
    for p in sorted(world.peds, key=lambda p: p.iid):
        h = np.array([row[:5] for row in p.hist], dtype=float)
        phases = [row[5] for row in p.hist]
        vel = _velocities(h[:, 1:3], dt)
        jit = np.random.default_rng(np.random.SeedSequence([seed, 11, p.iid])).uniform(
            -cfg.cues.head_yaw_jitter_rad, cfg.cues.head_yaw_jitter_rad, nk)
        intents[p.iid] = IntentRecord(p.intent, True, p.noisy, us(p.decision_t_s))
        for k in range(nk):
            row, ph = h[kf_steps[k]], phases[kf_steps[k]]
            amb = p.decision_t_s is None or kf_t[k] < p.decision_t_s - 1e-6
            keyframes[k].agents.append(pedestrian_state(cfg, p, row[1:3], float(row[3]), float(row[4]), ph,
                                                        vel[kf_steps[k]], float(jit[k]), bool(amb)))
    for a in statics:
        intents[a.iid] = static_intent(a)
        for kf in keyframes:
            kf.agents.append(static_state(a))
    for kf in keyframes:
        kf.agents.sort(key=lambda a: a.instance_id)
    rec = SceneRecord(name, town.name, seed, town.static_world(), keyframes, intents)
    return rec, find_overlaps(rec)


def scene_start_us(seed: int) -> int:
    """Timestamp [us] of a scene's first keyframe (scenes of different seeds do not share times)."""
    return BASE_TIMESTAMP_US + (seed % 100_000) * 100_000_000


def ego_pose(centre_xy: np.ndarray, yaw: float) -> np.ndarray:
    """(4, 4) T_global_ego of an ego whose box centre is at centre_xy (2,) [m] heading yaw [rad]."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = centre_xy - REAR_AXLE_BEHIND_CENTRE_M * np.array([c, s])
    return T


def vehicle_state(cfg: WorldConfig, v: Vehicle, xy: np.ndarray, yaw: float, speed_mps: float,
                  velocity: np.ndarray, cue: CueState) -> AgentState:
    """A moving vehicle's AgentState at box centre xy (2,) [m], heading yaw [rad], with its cue's lamps."""
    left, right = lamp_sides(cue)
    trans = np.array([xy[0], xy[1], v.size_wlh[2] / 2])
    visual = AgentVisual(v.iid, v.kind, v.size_wlh.copy(), trans, yaw, v.color, LampState(left, right, cue.brake, True))
    attr = "vehicle.moving" if speed_mps > cfg.cues.stopped_speed_mps else "vehicle.stopped"
    return AgentState(v.iid, v.kind, CATEGORY[v.kind], attr, trans, v.size_wlh.copy(), yaw,
                      np.array(velocity, dtype=float), visual, cue)


def pedestrian_state(cfg: WorldConfig, p: Pedestrian, xy: np.ndarray, yaw: float, speed_mps: float, phase: str,
                     velocity: np.ndarray, jitter_rad: float, ambiguous: bool) -> AgentState:
    """A pedestrian's AgentState in walking `phase`; its head turned by the head cue (+ jitter) [rad]."""
    rel = pedestrian_head_rel(phase, p.intent, p.noisy, yaw, p.traffic_yaw, cfg.cues, jitter_rad)
    cue = CueState(head_yaw=float(yaw + rel), intent=p.intent, ambiguous=ambiguous)
    trans = np.array([xy[0], xy[1], p.size_wlh[2] / 2])
    visual = AgentVisual(p.iid, AgentKind.PEDESTRIAN, p.size_wlh.copy(), trans, yaw, p.color, head_yaw=float(rel))
    attr = "pedestrian.moving" if speed_mps > 0.2 else "pedestrian.standing"
    return AgentState(p.iid, AgentKind.PEDESTRIAN, "human.pedestrian.adult", attr, trans, p.size_wlh.copy(), yaw,
                      np.array(velocity, dtype=float), visual, cue)


STATIC_CATEGORY = {AgentKind.PARKED_CAR: "vehicle.car", AgentKind.CONE: "movable_object.trafficcone",
                   AgentKind.BARRIER: "movable_object.barrier"}


def static_intent(a: StaticAgent) -> IntentRecord:
    """The IntentRecord of a parked car ("parked") or clutter ("static")."""
    return IntentRecord("parked" if a.kind is AgentKind.PARKED_CAR else "static", False, False, None)


def static_state(a: StaticAgent) -> AgentState:
    """A parked car's or a piece of clutter's AgentState (the same at every keyframe)."""
    parked = a.kind is AgentKind.PARKED_CAR
    trans = np.array([a.center[0], a.center[1], a.size_wlh[2] / 2])
    visual = AgentVisual(a.iid, a.kind, a.size_wlh.copy(), trans.copy(), a.yaw, a.color,
                         LampState(False, False, False, False))
    return AgentState(a.iid, a.kind, STATIC_CATEGORY[a.kind], "vehicle.parked" if parked else "", trans.copy(),
                      a.size_wlh.copy(), a.yaw, np.zeros(2), visual, CueState(intent=static_intent(a).intent))


def _velocities(xy: np.ndarray, dt: float) -> np.ndarray:
    """(T, 2) velocities by central differences (one-sided at the ends) [m/s]."""
    if len(xy) < 2:
        return np.zeros_like(xy)
    return np.gradient(xy, dt, axis=0)


def find_overlaps(rec: SceneRecord) -> list[tuple[int, int, int]]:
    """(keyframe, instance a, instance b) for every pair of overlapping boxes; the ego counts as id 0."""
    out = []
    for k, kf in enumerate(rec.keyframes):
        T = kf.T_global_ego
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        ego_c = T[:2, 3] + REAR_AXLE_BEHIND_CENTRE_M * np.array([np.cos(yaw), np.sin(yaw)])
        ids = [0] + [a.instance_id for a in kf.agents]
        centres = np.array([ego_c] + [a.translation[:2] for a in kf.agents])
        sizes = np.array([[1.85, 4.6]] + [a.size_wlh[:2] for a in kf.agents])
        yaws = np.array([yaw] + [a.yaw for a in kf.agents])
        for i, j in boxes_overlap(centres, sizes, yaws):
            out.append((k, ids[i], ids[j]))
    return out
