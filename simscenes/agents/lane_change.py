"""Planned lane changes on the arterial, gated by MOBIL's safety criterion.

Each arterial vehicle draws a decision time. A vehicle whose intent is a lane change starts it at the
first step after that time at which MOBIL (Kesting et al.) deems it safe: the new follower would not
have to brake harder than LANE_CHANGE_MAX_BRAKING_IMPOSED, and neither would the changer behind its
new leader. (MOBIL's incentive term decides *whether* to change; here the intent already did.) The
lateral offset then decays smoothly: lat(t) = lat0 (1 - 3 tau^2 + 2 tau^3), tau = (t - t0) / T.
"""
from __future__ import annotations

from highway_env.vehicle.behavior import IDMVehicle

from simscenes.agents.vehicles import LaneChange, Vehicle, idm_accel
from simscenes.town.town import Town

MAX_BRAKING_IMPOSED = IDMVehicle.LANE_CHANGE_MAX_BRAKING_IMPOSED  # [m/s^2] 2.0
DURATION_S = 4.0


def _neighbours(v: Vehicle, vehicles: list[Vehicle], route) -> tuple[Vehicle | None, Vehicle | None]:
    """Nearest vehicle ahead and behind on `route` (same arclength axis: parallel straight lanes)."""
    ahead = behind = None
    for o in vehicles:
        if o is v or (o.route is not route and o.old_route is not route):
            continue
        if o.s >= v.s and (ahead is None or o.s < ahead.s):
            ahead = o
        if o.s < v.s and (behind is None or o.s > behind.s):
            behind = o
    return ahead, behind


def mobil_safe(v: Vehicle, vehicles: list[Vehicle], target) -> bool:
    """MOBIL safety criterion for moving `v` onto route `target`."""
    ahead, behind = _neighbours(v, vehicles, target)
    if ahead is not None:
        gap = ahead.s - v.s - (ahead.length + v.length) / 2
        if gap < 4.0 or idm_accel(v.v, v.v0, gap, ahead.v) < -MAX_BRAKING_IMPOSED:
            return False
    if behind is not None:
        gap = v.s - behind.s - (behind.length + v.length) / 2
        if gap < 4.0 or idm_accel(behind.v, behind.v0, gap, v.v) < -MAX_BRAKING_IMPOSED:
            return False
    return True


def lane_change_step(v: Vehicle, vehicles: list[Vehicle], town: Town, t_s: float, dt: float) -> None:
    """Start a due lane change when safe, and advance one in progress."""
    if v.lane_change is not None:
        tau = min(1.0, (t_s + dt - v.lane_change.t0_s) / v.lane_change.duration_s)
        v.lat = v.lane_change.lat0 * (1.0 - 3 * tau ** 2 + 2 * tau ** 3)
        if tau >= 1.0:
            v.lat, v.lane_change, v.old_route = 0.0, None, None
            v.manoeuvre_end_t_s = t_s + dt
        return
    if v.lc_plan_t_s is None or t_s < v.lc_plan_t_s or v.decision_t_s is not None:
        return
    if not v.intent.startswith("lane_change"):
        v.decision_t_s = v.lc_plan_t_s  # keeping the lane: from now on its intent counts as shown
        return
    info = town.lanes[v.route.lanes[0]]
    side = "left" if v.intent == "lane_change_left" else "right"
    target_key = info.left if side == "left" else info.right
    target = next(r for r in town.routes if r.lanes[0] == target_key)
    # stay clear of crosswalks: do not start a change that would end on one
    if any(s0 - 5.0 < v.s + v.v * DURATION_S and v.s < s1 + 2.0 for s0, s1, _ in v.route.crosswalks):
        return
    if not mobil_safe(v, vehicles, target):
        return
    w = info.width
    v.old_route, v.route = v.route, target
    v.lat = -w if side == "left" else w  # the car sits on the right (left) of its new lane
    v.lane_change = LaneChange(t_s + dt, v.lat, DURATION_S, side)
    v.decision_t_s = t_s + dt
