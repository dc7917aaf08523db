"""Who is in a scene: the ego, moving vehicles, pedestrians, parked cars and clutter, drawn from
the scene's numpy Generator (never a global RNG) in a fixed order."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from renderers.types import AgentKind
from simscenes.agents.pedestrians import SIZE_RANGE, Pedestrian, kerb_path
from simscenes.agents.vehicles import SIZES, Vehicle, desired_speed
from simscenes.config import WorldConfig
from simscenes.cues import TurnSignal
from simscenes.town.base import Route
from simscenes.town.town import Town

CAR_COLOURS = ((0.75, 0.1, 0.1), (0.1, 0.2, 0.6), (0.9, 0.9, 0.9), (0.15, 0.15, 0.15), (0.55, 0.55, 0.6),
               (0.1, 0.45, 0.2), (0.85, 0.65, 0.1), (0.35, 0.2, 0.1))


@dataclass
class StaticAgent:
    """A parked car, cone or barrier: fixed pose for the whole scene."""

    iid: int
    kind: AgentKind
    size_wlh: np.ndarray
    center: np.ndarray
    yaw: float
    color: tuple[float, float, float]


@dataclass
class VehicleExtras:
    """Per-vehicle draws used only by the cues: blink phase and the side a noisy straight fakes."""

    phase: float
    fake_side: TurnSignal


def lane_intents(town: Town, route: Route) -> list[str]:
    """Intents possible from the route's entry lane (arterial: lane keeping and lane changes)."""
    if town.kind != "arterial":
        return sorted({r.intent for r in town.routes_from(route.lanes[0])})
    info = town.lanes[route.lanes[0]]
    out = ["straight"]
    if info.left is not None:
        out.append("lane_change_left")
    if info.right is not None:
        out.append("lane_change_right")
    return out


def draw_vehicle(rng: np.random.Generator, cfg: WorldConfig, town: Town, iid: int, entry, s: float | None,
                 t_s: float, is_ego: bool = False) -> tuple[Vehicle, VehicleExtras]:
    """A vehicle on a route from lane `entry`; intent uniform over what the lane allows (balanced)."""
    u = rng.random()
    kind = AgentKind.CAR
    if not is_ego:
        kind = AgentKind.TRUCK if u < cfg.truck_share else AgentKind.BUS if u < cfg.truck_share + cfg.bus_share \
            else AgentKind.CAR
    wr, lr, hr = SIZES[kind]
    size = np.array([rng.uniform(*wr), rng.uniform(*lr), rng.uniform(*hr)])
    if is_ego:
        size = np.array([1.85, 4.6, 1.6])  # the renderer's rig sits on this car; it is never drawn
    routes = town.routes_from(entry)
    intents = lane_intents(town, routes[0])
    intent = intents[int(rng.integers(len(intents)))]
    if town.kind == "arterial":
        route = routes[0]
    else:
        route = [r for r in routes if r.intent == intent][0]
    v0 = float(rng.uniform(9.0, 12.5) if town.kind == "arterial" else rng.uniform(8.0, 11.0))
    if is_ego:  # a slow ego stays near the junction and its traffic for the whole scene
        v0 = float(rng.uniform(6.0, 8.0))
    v_j = 5.0 if town.kind == "roundabout" else 4.5
    color = CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]
    noisy = bool(rng.random() < cfg.cue_noise)
    extras = VehicleExtras(phase=float(rng.random()), fake_side=TurnSignal.LEFT if rng.random() < 0.5
                           else TurnSignal.RIGHT)
    lc_t = float(t_s + rng.uniform(3.0, 12.0))
    veh = Vehicle(iid=iid, kind=kind, size_wlh=size, color=color, route=route, s=0.0, v=0.0, v0=v0,
                  v_junction=v_j, intent=intent, noisy=noisy, is_ego=is_ego, spawn_t_s=t_s)
    veh.s = size[1] / 2 + 0.5 if s is None else s
    if town.kind == "arterial":
        veh.lc_plan_t_s = lc_t
    veh.v = desired_speed(veh)
    return veh, extras


def free_at(vehicles: list[Vehicle], route: Route, s: float, half_len: float, clearance: float) -> bool:
    """Room for a box at route arclength s: `clearance` metres (bumper to bumper) to vehicles in the
    same lane, and no box of any other vehicle within 1 m."""
    if not vehicles:
        return True
    p, _ = route.pose(s)
    lane = route.lanes[route.lane_at(s)]
    q = np.array([o.pose()[0] for o in vehicles])
    d = np.hypot(q[:, 0] - p[0], q[:, 1] - p[1])
    reach = half_len + np.array([o.length / 2 for o in vehicles])
    if np.any(d < reach + 1.0):
        return False
    same = np.array([o.route.lanes[o.route.lane_at(o.s)] == lane for o in vehicles])
    return not np.any(same & (d < reach + clearance))


def initial_vehicles(rng: np.random.Generator, cfg: WorldConfig, town: Town, first_iid: int,
                     existing: list[Vehicle]) -> list[tuple[Vehicle, VehicleExtras]]:
    """cfg.num_vehicles vehicles spread along the entry lanes before their junctions."""
    out = []
    entries = town.entry_lanes
    tries = 0
    # the arterial is long: more vehicles, those going the ego's way placed around it
    count = int(round(cfg.num_vehicles * (1.4 if town.kind == "arterial" else 1.0)))
    ego = existing[0] if existing else None
    while len(out) < count and tries < count * 20:
        tries += 1
        entry = entries[int(rng.integers(len(entries)))]
        veh, ex = draw_vehicle(rng, cfg, town, first_iid + len(out), entry, None, 0.0)
        r = veh.route
        hi = (r.stop_s if r.stop_s is not None else r.length) - veh.length / 2 - 2.0
        lo = veh.length / 2 + 1.0
        if r.junction_span is not None:  # most traffic within 70 m of the junction, where the ego is
            lo = max(lo, hi - 65.0)
        if r.junction_span is not None and rng.random() < 0.35:  # already through, driving away
            lo = r.junction_span[1] + veh.length / 2 + 3.0
            hi = min(r.length - veh.length / 2 - 5.0, lo + 60.0)
        if town.kind == "arterial" and ego is not None and r.lanes[0][:2] == ego.route.lanes[0][:2]:
            lo, hi = max(lo, ego.s - 50.0), min(hi, ego.s + 130.0)
        if hi <= lo:
            continue
        veh.s = float(rng.uniform(lo, hi))
        veh.v = desired_speed(veh)
        if free_at(existing + [v for v, _ in out], r, veh.s, veh.length / 2, 3.0 + veh.v * 0.9):
            out.append((veh, ex))
    return out


def pedestrians(rng: np.random.Generator, cfg: WorldConfig, town: Town, first_iid: int) -> list[Pedestrian]:
    """Up to cfg.num_pedestrians pedestrians, half crossing, half waiting.

    A first wave takes one crosswalk side each; more pedestrians follow, from further out, to sides
    whose first pedestrian crosses (and so frees the kerb spot), queueing behind it if need be.
    """
    sites = [(ci, side) for ci in range(len(town.crosswalks)) for side in (0, 1)]
    first = rng.permutation(len(sites))[: cfg.num_pedestrians].tolist()
    n1 = len(first)
    intents = (["cross"] * ((n1 + 1) // 2) + ["wait"] * (n1 // 2))
    intents = [intents[i] for i in rng.permutation(n1)]
    plan = [(sites[i], intent, float(rng.uniform(2.0, 14.0))) for i, intent in zip(first, intents)]
    free = [site for site, intent, _ in plan if intent == "cross"]
    n2 = min(cfg.num_pedestrians - n1, len(free))
    intents2 = (["cross"] * ((n2 + 1) // 2) + ["wait"] * (n2 // 2))
    for site, intent in zip(free[:n2], [intents2[i] for i in rng.permutation(n2)]):
        plan.append((site, intent, float(rng.uniform(18.0, 30.0))))
    out = []
    for j, ((ci, side), intent, approach_m) in enumerate(plan):
        cw = town.crosswalks[ci]
        path, spot_idx, face, traffic = kerb_path(cw, side, approach_m, 25.0)
        size = np.array([rng.uniform(*SIZE_RANGE[0]), rng.uniform(*SIZE_RANGE[1]), rng.uniform(*SIZE_RANGE[2])])
        shade = rng.uniform(0.1, 0.9, 3)
        p = Pedestrian(iid=first_iid + j, size_wlh=size, color=tuple(float(c) for c in shade), intent=str(intent),
                       crosswalk=ci, side=side, path=path, spot_idx=spot_idx, speed=float(rng.uniform(1.1, 1.6)),
                       dwell_s=float(rng.uniform(1.0, 4.0)), face_yaw=face, traffic_yaw=traffic,
                       noisy=bool(rng.random() < cfg.cue_noise))
        p.pos = path[0].copy()
        d = path[1] - path[0]
        p.yaw = float(np.arctan2(d[1], d[0]))
        out.append(p)
    return out


def static_agents(rng: np.random.Generator, cfg: WorldConfig, town: Town, first_iid: int) -> list[StaticAgent]:
    """Parked cars and clutter (cones, barriers) on free kerb slots."""
    slots = rng.permutation(len(town.parking))
    out: list[StaticAgent] = []
    iid = first_iid
    n_park = min(cfg.num_parked, len(slots))
    for j in slots[:n_park].tolist():
        spot = town.parking[j]
        size = np.array([rng.uniform(1.75, 1.95), rng.uniform(4.2, 4.8), rng.uniform(1.45, 1.65)])
        color = CAR_COLOURS[int(rng.integers(len(CAR_COLOURS)))]
        out.append(StaticAgent(iid, AgentKind.PARKED_CAR, size, spot.center.copy(), spot.yaw, color))
        iid += 1
    for j in slots[n_park:n_park + cfg.num_clutter].tolist():
        spot = town.parking[j]
        fwd = np.array([np.cos(spot.yaw), np.sin(spot.yaw)])
        if rng.random() < 0.5:
            out.append(StaticAgent(iid, AgentKind.BARRIER, np.array([0.5, 2.0, 1.0]), spot.center.copy(), spot.yaw,
                                   (0.9, 0.9, 0.9)))
            iid += 1
        else:
            for k in (-1, 0, 1):
                out.append(StaticAgent(iid, AgentKind.CONE, np.array([0.4, 0.4, 0.7]), spot.center + fwd * 1.6 * k,
                                       spot.yaw, (1.0, 0.45, 0.0)))
                iid += 1
    return out
