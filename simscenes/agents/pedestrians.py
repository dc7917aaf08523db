"""Pedestrians: walk the sidewalk to a kerb spot beside a crosswalk, stop for a random dwell, then
cross (intent "cross") or stay at the kerb (intent "wait").

Both intents walk, stop and face the road identically until the decision, so their motion does not
tell them apart (ambiguity by design); only the head does (simscenes.cues). The decision comes once
the dwell is over *and* no vehicle is about to reach the crossing; waiters obey the same gap rule, so
even the length of the stop carries no information.

Kerb spots (per crosswalk side k, with kerb direction d_k pointing from the road onto the sidewalk):
spot = kerb + 0.5 d_k + o_k along, with o_0 = +w/4 and o_1 = -w/4, so the two sides cross on
different lines. Pedestrians arrive on the sidewalk 1.3 m from the kerb and leave 0.5 m from its far
edge, so arrivals, departures and waiting spots keep about 1 m apart. A pedestrian stops while
another stands within 1.1 m ahead of it (so a second one queues behind a first at the kerb).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simscenes.town.base import Crosswalk

SIZE_RANGE = ((0.55, 0.75), (0.55, 0.8), (1.6, 1.9))  # width, length, height [m]
TURN_RATE = 4.0  # [rad/s] body yaw rate limit


@dataclass
class Pedestrian:
    """A pedestrian heading for a crosswalk.

    Attributes:
        path: (P, 2) waypoints: start -> arrival -> kerb spot (index `spot_idx`) -> crossing -> departure.
        crosswalk / side: which crossing and which of its two sides it starts on.
        phase: "approach", "dwell", "cross", "depart", "stand".
        face_yaw: body yaw while standing at the kerb (facing across) [rad].
        traffic_yaw: direction to look at when watching approaching traffic [rad].
        hist: per step rows (t, x, y, yaw, speed, phase code).
    """

    iid: int
    size_wlh: np.ndarray
    color: tuple[float, float, float]
    intent: str
    crosswalk: int
    side: int
    path: np.ndarray
    spot_idx: int
    speed: float
    dwell_s: float
    face_yaw: float
    traffic_yaw: float
    noisy: bool = False
    pos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    yaw: float = 0.0
    seg: int = 0
    phase: str = "approach"
    arrive_t_s: float | None = None
    decision_t_s: float | None = None
    v_now: float = 0.0
    hist: list = field(default_factory=list)


PHASES = ("approach", "dwell", "cross", "depart", "stand")


def kerb_path(cw: Crosswalk, side: int, approach_m: float, depart_m: float) -> tuple[np.ndarray, int, float, float]:
    """Waypoints (P, 2), kerb-spot index, facing yaw and traffic yaw for a crossing from `side`."""
    d = cw.across if side == 1 else -cw.across  # from the road centre towards this side's sidewalk
    o = (cw.width / 4) * (1 if side == 0 else -1)
    kerb = cw.centre + d * cw.half_length
    spot = kerb + d * 0.5 + cw.along * o
    arrive = spot + d * 0.8
    start = arrive + cw.along * approach_m
    far = cw.centre - d * (cw.half_length + 0.5) + cw.along * o
    far_in = far - d * (cw.sidewalk_width - 1.0)
    out = far_in + cw.along * depart_m
    path = np.array([start, arrive, spot, far, far_in, out])
    face = float(np.arctan2(-d[1], -d[0]))
    tf = cw.traffic_from[side]
    return path, 2, face, float(np.arctan2(tf[1], tf[0]))


def _turn(yaw: float, target: float, dt: float) -> float:
    d = (target - yaw + np.pi) % (2 * np.pi) - np.pi
    return yaw + float(np.clip(d, -TURN_RATE * dt, TURN_RATE * dt))


def step_pedestrian(p: Pedestrian, t_s: float, dt: float, gap_clear: bool, blocked: bool) -> None:
    """Advance one pedestrian by dt. `gap_clear`: no vehicle about to reach its crossing;
    `blocked`: another pedestrian stands right ahead of it."""
    if p.phase == "dwell":
        p.v_now = 0.0
        p.yaw = _turn(p.yaw, p.face_yaw, dt)
        if t_s - p.arrive_t_s >= p.dwell_s and gap_clear:
            p.decision_t_s = t_s
            p.phase = "cross" if p.intent == "cross" else "stand"
        return
    if p.phase == "stand":
        p.v_now = 0.0
        p.yaw = _turn(p.yaw, p.face_yaw, dt)
        return
    if blocked:
        p.v_now = 0.0
        return
    remaining = p.speed * dt
    while remaining > 1e-9 and p.seg < len(p.path) - 1:
        target = p.path[p.seg + 1]
        delta = target - p.pos
        dist = float(np.linalg.norm(delta))
        if dist > 1e-9:
            p.yaw = _turn(p.yaw, float(np.arctan2(delta[1], delta[0])), dt)
        if dist <= remaining:
            p.pos = target.copy()
            remaining -= dist
            p.seg += 1
            if p.seg == p.spot_idx and p.phase == "approach":
                p.phase, p.arrive_t_s = "dwell", t_s
                break
            if p.phase == "cross" and p.seg >= p.spot_idx + 1:
                p.phase = "depart"
        else:
            p.pos = p.pos + delta / dist * remaining
            remaining = 0.0
    p.v_now = 0.0 if p.seg >= len(p.path) - 1 else p.speed
    if p.seg >= len(p.path) - 1:
        p.phase = "stand" if p.phase == "depart" else p.phase


def on_crosswalk(p: Pedestrian) -> bool:
    """Whether the pedestrian is on (or stepping onto) its crossing."""
    return p.phase == "cross"
