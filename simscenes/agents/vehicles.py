"""Vehicles that follow routes: IDM longitudinal control with highway-env's constants, and the
obstacles (leaders on the path, stop lines, occupied crosswalks) that feed it.

A vehicle's state is its route arclength `s` of the box centre, speed `v` along the route and a
lateral offset `lat` (left positive, used during lane changes). The IDM (Treiber et al.):

    a = a_max * (1 - (v / v0)^delta - (s*(v, dv) / gap)^2),   s* = s0 + v T + v dv / (2 sqrt(a_max b))

with gap the bumper-to-bumper distance to the obstacle ahead and dv = v - v_obstacle.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from renderers.types import AgentKind
from simscenes.town.base import POLYLINE_STEP_M, Route

A_MAX = IDMVehicle.COMFORT_ACC_MAX  # [m/s^2] 3.0
B_COMF = 3.0  # [m/s^2] comfortable deceleration in the IDM braking term (urban; highway-env uses 5)
DELTA = IDMVehicle.DELTA  # 4.0
TIME_WANTED_S = 1.2  # [s] urban headway (highway-env: 1.5)
S0_M = 2.5  # [m] standstill bumper gap
A_MIN = -8.0  # [m/s^2] emergency braking limit
APPROACH_DECEL = 1.2  # [m/s^2] everyone slows to the junction speed at this rate, whatever the intent
LOOKAHEAD_M = 45.0

SIZES = {  # kind -> (width, length, height) ranges [m]
    AgentKind.CAR: ((1.75, 2.0), (4.2, 4.9), (1.45, 1.7)),
    AgentKind.TRUCK: ((2.3, 2.5), (6.5, 8.0), (2.8, 3.3)),
    AgentKind.BUS: ((2.5, 2.6), (10.5, 12.0), (3.0, 3.3)),
}
CATEGORY = {AgentKind.CAR: "vehicle.car", AgentKind.TRUCK: "vehicle.truck", AgentKind.BUS: "vehicle.bus.rigid",
            AgentKind.PARKED_CAR: "vehicle.car"}


@dataclass
class LaneChange:
    """A lane change in progress: offset `lat0` [m] at `t0_s`, decaying to 0 over `duration_s`."""

    t0_s: float
    lat0: float
    duration_s: float
    direction: str  # "left" / "right"


@dataclass
class Vehicle:
    """A moving vehicle (or the ego).

    Attributes:
        iid: instance id (>= 1; the ego is 0 and never annotated).
        kind: CAR / TRUCK / BUS.
        size_wlh: (3,) box size [m].
        route: the route it drives; s / v / lat: state (see module docstring).
        v0: cruise speed [m/s]; v_junction: speed through junctions [m/s].
        intent: "straight" / "left" / "right" / "lane_change_left" / "lane_change_right".
        decision_t_s: time the manoeuvre started (or, for "straight", would have been readable).
        lc_plan_t_s: arterial only: time from which the planned lane change may start.
        granted: holds a junction reservation.
        hist: per simulation step (t, x, y, yaw, v, a, lat_rate) rows.
    """

    iid: int
    kind: AgentKind
    size_wlh: np.ndarray
    color: tuple[float, float, float]
    route: Route
    s: float
    v: float
    v0: float
    v_junction: float
    intent: str
    lat: float = 0.0
    noisy: bool = False
    is_ego: bool = False
    granted: bool = False
    requested_t_s: float | None = None
    decision_t_s: float | None = None
    manoeuvre_end_t_s: float | None = None
    lc_plan_t_s: float | None = None
    lane_change: LaneChange | None = None
    old_route: Route | None = None
    spawn_t_s: float = 0.0
    done: bool = False
    hist: list = field(default_factory=list)
    _pose_key: tuple | None = field(default=None, repr=False, compare=False)
    _pose: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def length(self) -> float:
        """Box length [m]."""
        return float(self.size_wlh[1])

    @property
    def width(self) -> float:
        """Box width [m]."""
        return float(self.size_wlh[0])

    def pose(self) -> tuple[np.ndarray, float]:
        """Box centre (2,) and yaw [rad] now (memoised on route, s and lat: it is asked for often)."""
        key = (id(self.route), self.s, self.lat)
        if self._pose_key != key:
            self._pose_key, self._pose = key, self.route.pose(self.s, self.lat)
        return self._pose


def idm_accel(v: float, v0: float, gap: float, v_lead: float) -> float:
    """IDM acceleration [m/s^2] towards desired speed v0 behind an obstacle `gap` metres ahead."""
    v0 = max(v0, 0.1)
    free = 1.0 - (max(v, 0.0) / v0) ** DELTA
    if gap == np.inf:
        return A_MAX * free
    s_star = S0_M + max(0.0, v * TIME_WANTED_S + v * (v - v_lead) / (2.0 * np.sqrt(A_MAX * B_COMF)))
    return A_MAX * (free - (s_star / max(gap, 0.1)) ** 2)


def desired_speed(veh: Vehicle) -> float:
    """Speed the driver wants here: cruise, slowing to the junction speed before the stop line.

    The profile depends only on the distance to the stop line, never on the intent, so that turning
    and straight vehicles approach alike (ambiguity by design).
    """
    r = veh.route
    if r.junction_span is None:
        return veh.v0
    s0, s1 = r.junction_span
    front = veh.s + veh.length / 2
    if front < s0:
        return min(veh.v0, float(np.sqrt(veh.v_junction ** 2 + 2 * APPROACH_DECEL * (s0 - front))))
    if r.decision_s is not None and veh.intent == "straight" and veh.s >= r.decision_s:
        return veh.v0  # past the decision point the intent may show: straight drivers speed up
    if veh.s - veh.length / 2 < s1:
        return min(veh.v0, veh.v_junction)
    return veh.v0


def path_leaders(vehicles: list[Vehicle], routes: list[Route], xy: np.ndarray, half: np.ndarray,
                 speed: np.ndarray, yaw: np.ndarray, self_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest agent ahead in each vehicle's path corridor: bumper gaps (V,) [m] and speeds along (V,).

    vehicles / routes: V vehicles and the route whose corridor to search (usually their own);
    xy (N, 2), half (N, 2) half (width, length), speed (N,), yaw (N,): all agents; self_index (V,):
    each vehicle's own row in those arrays. The corridor is the vehicle's half width plus the other
    box's lateral half extent plus 0.4 m, from the vehicle's centre to LOOKAHEAD_M ahead.
    """
    V, M = len(vehicles), int(LOOKAHEAD_M / POLYLINE_STEP_M) + 3
    P = np.empty((V, M, 2))
    S = np.full((V, M), np.inf)
    for i, (veh, r) in enumerate(zip(vehicles, routes)):
        i0 = max(int(np.searchsorted(r.s, veh.s)) - 1, 0)
        pts, ss = r.points[i0:i0 + M], r.s[i0:i0 + M]
        P[i, :len(pts)], S[i, :len(pts)] = pts, ss
        P[i, len(pts):] = pts[-1]
    seg = np.diff(P, axis=1)
    seg_yaw = np.arctan2(seg[..., 1], seg[..., 0])
    seg_yaw = np.concatenate([seg_yaw, seg_yaw[:, -1:]], axis=1)  # (V, M)
    # squared distances agent -> path point by |x|^2 + |p|^2 - 2 x.p (one batched matmul, no 4-D temporary)
    d2 = (xy ** 2).sum(axis=1)[None, :, None] + (P ** 2).sum(axis=2)[:, None, :] \
        - 2.0 * np.einsum("nk,vmk->vnm", xy, P)  # (V, N, M)
    d2 = np.where(np.isfinite(S)[:, None, :], d2, np.inf)
    j = d2.argmin(axis=2)  # (V, N)
    lat_d = np.sqrt(np.maximum(np.take_along_axis(d2, j[..., None], axis=2)[..., 0], 0.0))
    s_now = np.array([v.s for v in vehicles])
    ahead = np.take_along_axis(S, j, axis=1) - s_now[:, None]
    rel = yaw[None, :] - np.take_along_axis(seg_yaw, j, axis=1)
    c, sn = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    ext = c * half[None, :, 1] + sn * half[None, :, 0]
    lat_ext = sn * half[None, :, 1] + c * half[None, :, 0]
    widths = np.array([v.width for v in vehicles])
    lengths = np.array([v.length for v in vehicles])
    inside = (lat_d < widths[:, None] / 2 + lat_ext + 0.4) & (ahead > 0.0) & (ahead < LOOKAHEAD_M)
    inside[np.arange(V), self_index] = False
    gaps = np.where(inside, ahead - lengths[:, None] / 2 - ext, np.inf)
    k = gaps.argmin(axis=1)
    best = gaps[np.arange(V), k]
    v_lead = speed[k] * np.cos(rel[np.arange(V), k])
    return best, np.where(np.isfinite(best), v_lead, 0.0)
