"""The driven ego: highway-env's kinematic bicycle model, and its two action types.

State: box centre (x, y) [m], heading psi [rad], speed v [m/s]. With acceleration a and front-wheel
angle delta held over one simulation step dt (highway-env's `Vehicle.step`):

    beta  = arctan(tan(delta) / 2)                 slip angle at the centre
    x    += v cos(psi + beta) dt,   y += v sin(psi + beta) dt
    psi  += v sin(beta) / (L / 2) dt
    v     = max(0, v + a dt)                        (no reverse)

ContinuousAction: (a, delta) = lmap of the action in [-1, 1]^2 onto the configured ranges.
DiscreteMetaAction: highway-env's LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER. A target speed
(stepped through `target_speeds`) is tracked with a = KP_A (v* - v), the route's centre line (or,
after a lane change, the neighbouring lane's) with highway-env's `steering_control` law; lanes
exist to the side only on the arterial, elsewhere a lane change is a no-op, as in highway-env when
the lane is unreachable.

The ego keeps its route's arclength `s` and lateral offset `lat` up to date (its projection on the
route), so that junction reservations, other drivers' leaders and crossings treat it as before.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from highway_env import utils
from highway_env.envs.common.action import DiscreteMetaAction
from highway_env.vehicle.controller import ControlledVehicle

from simscenes.agents.vehicles import Vehicle
from simscenes.town.base import Route
from simscenes.town.town import Town

META_ACTIONS = DiscreteMetaAction.ACTIONS_ALL  # {0: "LANE_LEFT", 1: "IDLE", 2: "LANE_RIGHT", 3: "FASTER", 4: "SLOWER"}


@dataclass
class DrivenEgo(Vehicle):
    """The ego under the policy's control: a free pose instead of a pose read off the route.

    Attributes:
        xy: (2,) box centre [m]; heading: [rad]; steering: the last front-wheel angle [rad];
        accel: the last acceleration [m/s^2].
    """

    xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    heading: float = 0.0
    steering: float = 0.0
    accel: float = 0.0

    def pose(self) -> tuple[np.ndarray, float]:
        """Box centre (2,) and heading [rad]."""
        return self.xy.copy(), float(self.heading)

    @classmethod
    def take_over(cls, ego: Vehicle) -> DrivenEgo:
        """The same car (route, size, speed) at the pose its route puts it, now driven."""
        xy, heading = ego.pose()
        fields = {k: getattr(ego, k) for k in Vehicle.__dataclass_fields__ if not k.startswith("_")}
        return cls(**fields, xy=np.asarray(xy, dtype=float), heading=float(heading))


def bicycle_step(ego: DrivenEgo, accel: float, steering: float, dt: float) -> None:
    """Advance the ego's pose and speed by dt [s] (equations in the module docstring)."""
    beta = np.arctan(0.5 * np.tan(steering))
    ego.xy = ego.xy + ego.v * np.array([np.cos(ego.heading + beta), np.sin(ego.heading + beta)]) * dt
    ego.heading = float(utils.wrap_to_pi(ego.heading + ego.v * np.sin(beta) / (ego.length / 2) * dt))
    ego.v = max(0.0, ego.v + accel * dt)
    ego.accel, ego.steering = float(accel), float(steering)


def project_on_route(route: Route, xy: np.ndarray, s_hint: float) -> tuple[float, float]:
    """(s, lateral) of point xy on the route [m]: nearest polyline point within 30 m of s_hint,
    refined on that lane (lateral positive to the left)."""
    i0 = int(np.searchsorted(route.s, s_hint - 10.0))
    i1 = int(np.searchsorted(route.s, s_hint + 20.0)) + 1
    pts = route.points[i0:i1]
    j = i0 + int(np.argmin(((pts - xy) ** 2).sum(axis=1)))
    k = route.lane_at(float(route.s[j]))
    ds, lat = route.lane_objs[k].local_coordinates(np.asarray(xy, dtype=float))
    s = float(np.clip(route.starts[k] + ds, 0.0, route.length))
    return s, float(lat)


def steering_control(ego: DrivenEgo) -> float:
    """highway-env's ControlledVehicle.steering_control, on the ego's route [rad]."""
    C = ControlledVehicle
    _, future_heading = ego.route.pose(ego.s + ego.v * C.TAU_PURSUIT)
    lateral_speed_command = -C.KP_LATERAL * ego.lat
    heading_command = np.arcsin(np.clip(lateral_speed_command / utils.not_zero(ego.v), -1, 1))
    heading_ref = future_heading + np.clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate_command = C.KP_HEADING * utils.wrap_to_pi(heading_ref - ego.heading)
    slip_angle = np.arcsin(np.clip(ego.length / 2 / utils.not_zero(ego.v) * heading_rate_command, -1, 1))
    return float(np.clip(np.arctan(2 * np.tan(slip_angle)), -C.MAX_STEERING_ANGLE, C.MAX_STEERING_ANGLE))


@dataclass
class MetaController:
    """State of the DiscreteMetaAction driver: the index of the target speed."""

    target_speeds: np.ndarray
    speed_index: int = 0

    def reset(self, speed_mps: float) -> None:
        """Start at the target speed nearest the ego's speed."""
        self.speed_index = int(np.argmin(np.abs(self.target_speeds - speed_mps)))

    def act(self, ego: DrivenEgo, town: Town, action: int) -> None:
        """Apply a meta-action (index into META_ACTIONS): change the target speed or the lane."""
        name = META_ACTIONS[int(action)]
        n = len(self.target_speeds)
        if name == "FASTER":
            self.speed_index = min(self.speed_index + 1, n - 1)
        elif name == "SLOWER":
            self.speed_index = max(self.speed_index - 1, 0)
        elif name in ("LANE_LEFT", "LANE_RIGHT"):
            change_lane(ego, town, "left" if name == "LANE_LEFT" else "right")

    def control(self, ego: DrivenEgo) -> tuple[float, float]:
        """(acceleration [m/s^2], steering [rad]) for this simulation step."""
        target = float(self.target_speeds[self.speed_index])
        return ControlledVehicle.KP_A * (target - ego.v), steering_control(ego)


def change_lane(ego: DrivenEgo, town: Town, side: str) -> bool:
    """Move the ego's route to the neighbouring lane's (arterial); False where there is none."""
    info = town.lanes.get(ego.route.lanes[ego.route.lane_at(ego.s)])
    key = None if info is None else (info.left if side == "left" else info.right)
    target = next((r for r in town.routes if r.lanes[0] == key), None) if key is not None else None
    if target is None:
        return False
    ego.route = target
    ego.s, ego.lat = project_on_route(target, ego.xy, ego.s)
    return True
