"""The simulation loop: every 0.1 s, junction reservations, IDM accelerations, lane changes,
pedestrians, then vehicles entering and leaving. Histories are recorded at every step.

Order within a step is fixed (ego first, then by instance id) so that a seed gives the same scene on
any machine.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from simscenes.agents.junction import JunctionManager
from simscenes.agents.lane_change import lane_change_step
from simscenes.agents.pedestrians import Pedestrian, step_pedestrian
from simscenes.agents.population import VehicleExtras, draw_vehicle, free_at
from simscenes.agents.vehicles import (A_MAX, A_MIN, LOOKAHEAD_M, Vehicle, desired_speed, idm_accel,
                                       path_leaders)
from simscenes.config import WorldConfig
from simscenes.town.town import Town

PED_BLOCK_M = 1.1  # a pedestrian stops when another stands this close ahead of it


class World:
    """Mutable state of one scene being simulated."""

    def __init__(self, cfg: WorldConfig, town: Town, rng: np.random.Generator, ego: Vehicle,
                 vehicles: list[tuple[Vehicle, VehicleExtras]], peds: list[Pedestrian], next_iid: int):
        self.cfg, self.town, self.rng = cfg, town, rng
        self.ego = ego
        self.vehicles: list[Vehicle] = [ego] + [v for v, _ in vehicles]
        self.extras: dict[int, VehicleExtras] = {v.iid: e for v, e in vehicles}
        self.finished: list[Vehicle] = []
        self.peds = peds
        self.next_iid = next_iid
        self.junction = JunctionManager()
        self.step_index = 0
        self.first_step: dict[int, int] = {v.iid: 0 for v in self.vehicles}
        # Closed loop (simscenes.env): moves the ego instead of its IDM, called as ego_driver(ego, t_s, dt)
        # at the ego's turn in the step (first), so the others see it where a driven ego would be.
        self.ego_driver: Callable[[Vehicle, float, float], None] | None = None

    # ---- recording ----
    def record(self, t_s: float) -> None:
        """Append the current state of every live agent to its history."""
        for v in self.vehicles:
            p, yaw = v.pose()
            v.hist.append((t_s, p[0], p[1], yaw, v.v, 0.0, v.s, v.lat))
        for p in self.peds:
            p.hist.append((t_s, p.pos[0], p.pos[1], p.yaw, p.v_now, p.phase))

    # ---- one step ----
    def step(self, t_s: float, dt: float) -> None:
        """Advance everything from t_s to t_s + dt."""
        town = self.town
        crossing = [p for p in self.peds if p.phase == "cross"]
        positions = {v.iid: v.s for v in self.vehicles}
        self.junction.update_positions(positions)
        ready = set()
        for v in self.vehicles:
            r = v.route
            if r.junction_span is None or v.granted:
                continue
            front = v.s + v.length / 2
            req_dist = max(3.0, v.v ** 2 / (2 * 2.0) + 2.0)
            if front >= r.stop_s - req_dist:
                self.junction.request(v.iid, t_s, r, v.width, v.length, max(v.v0, v.v))
                # go only on green and with the crossings on the way through free, so that a
                # reservation is never held by someone waiting for pedestrians
                busy = any(self._ped_in_way(v, s0, s1, ci, crossing) for s0, s1, ci in r.crosswalks
                           if s0 < r.junction_span[1] + 10.0)
                if town.green(town.lanes[r.lanes[0]].arm, t_s) and not busy:
                    ready.add(v.iid)
        speeds = {v.iid: v.v for v in self.vehicles}
        for iid in self.junction.grant(positions, speeds, ready):
            for v in self.vehicles:
                if v.iid == iid:
                    v.granted = True

        # neighbourhood arrays: vehicles then pedestrians
        xy, yaw, half, speed, ids = [], [], [], [], []
        for v in self.vehicles:
            p, h = v.pose()
            xy.append(p), yaw.append(h), half.append((v.width / 2, v.length / 2)), speed.append(v.v)
            ids.append(v.iid)
        for p in self.peds:
            xy.append(p.pos), yaw.append(p.yaw), half.append((p.size_wlh[0] / 2, p.size_wlh[1] / 2))
            speed.append(p.v_now), ids.append(-p.iid)
        xy, yaw, half, speed = np.array(xy), np.array(yaw), np.array(half), np.array(speed)

        idx = np.arange(len(self.vehicles))
        gaps, v_leads = path_leaders(self.vehicles, [v.route for v in self.vehicles], xy, half, speed, yaw, idx)
        lc = [i for i, v in enumerate(self.vehicles) if v.old_route is not None]
        if lc:  # a vehicle changing lanes also watches the lane it is leaving
            g2, v2 = path_leaders([self.vehicles[i] for i in lc], [self.vehicles[i].old_route for i in lc],
                                  xy, half, speed, yaw, np.array(lc))
            for n, i in enumerate(lc):
                if g2[n] < gaps[i]:
                    gaps[i], v_leads[i] = g2[n], v2[n]
        accels = []
        for i, v in enumerate(self.vehicles):
            v_des = desired_speed(v)
            a = idm_accel(v.v, v_des, float(gaps[i]), float(v_leads[i]))
            front = v.s + v.length / 2
            r = v.route
            if r.junction_span is not None and not v.granted and front < r.stop_s + 1.0:
                a = min(a, idm_accel(v.v, v_des, max(r.stop_s - front, 0.05), 0.0))
            if v.granted:
                g = self.junction.yield_gap(v.iid, v.s)
                if g < LOOKAHEAD_M:
                    a = min(a, idm_accel(v.v, v_des, max(g, 0.05), 0.0))
            for s0, _s1, ci in r.crosswalks:
                if front < s0 + 0.3 and s0 - front < LOOKAHEAD_M and self._ped_in_way(v, s0, _s1, ci, crossing):
                    a = min(a, idm_accel(v.v, v_des, max(s0 - 0.6 - front, 0.05), 0.0))
            if v.is_ego:
                a = min(a, idm_accel(v.v, v_des, max(r.length - 3.0 - front, 0.05), 0.0))
            accels.append(min(max(a, A_MIN), A_MAX))

        for v, a in zip(self.vehicles, accels):
            if v.is_ego and self.ego_driver is not None:
                self.ego_driver(v, t_s, dt)
                self._track_manoeuvre(v, t_s + dt)
                continue
            v_new = max(0.0, v.v + a * dt)
            v.s += 0.5 * (v.v + v_new) * dt
            row = v.hist[-1]
            v.hist[-1] = row[:5] + ((v_new - v.v) / dt,) + row[6:]
            v.v = v_new
            if town.kind == "arterial":
                lane_change_step(v, self.vehicles, town, t_s, dt)
            self._track_manoeuvre(v, t_s + dt)

        for p in self.peds:
            step_pedestrian(p, t_s, dt, self._gap_clear(p), self._ped_blocked(p))

        self._despawn()
        self._spawn(t_s + dt)

    def _track_manoeuvre(self, v: Vehicle, t_s: float) -> None:
        r = v.route
        if r.decision_s is not None and v.decision_t_s is None and v.s >= r.decision_s and v.lc_plan_t_s is None:
            v.decision_t_s = t_s
        if r.junction_span is not None and v.manoeuvre_end_t_s is None and v.decision_t_s is not None:
            junction = [i for i, k in enumerate(r.lanes) if self.town.lanes[k].role == "junction"]
            if junction and v.s >= r.starts[junction[-1] + 1]:
                v.manoeuvre_end_t_s = t_s

    @staticmethod
    def _ped_in_way(v: Vehicle, s0: float, s1: float, ci: int, crossing: list[Pedestrian]) -> bool:
        """A pedestrian on crosswalk ci is in, or walking towards, the vehicle's lane there.

        Signed distance of the pedestrian past the route's crossing point, along its walking direction:
        anyone who has not yet passed 1 m beyond the lane's far edge counts (someone who has passed the
        lane and walks away does not), however far away on the crossing, because a vehicle starting
        from the stop line may need several seconds to clear the crossing.
        """
        mine = [p for p in crossing if p.crosswalk == ci]
        if not mine:
            return False
        x, _ = v.route.pose(0.5 * (s0 + s1))
        for p in mine:
            d = p.path[min(p.seg + 1, len(p.path) - 1)] - p.path[p.seg]
            n = float(np.hypot(d[0], d[1]))
            past = float((p.pos - x) @ d / n) if n > 1e-9 else 0.0
            if past < v.width / 2 + 1.0:
                return True
        return False

    def _gap_clear(self, p: Pedestrian) -> bool:
        """No vehicle on or about to reach this pedestrian's crosswalk."""
        if p.phase != "dwell":
            return True
        for v in self.vehicles:
            for s0, s1, ci in v.route.crosswalks:
                if ci != p.crosswalk:
                    continue
                front, rear = v.s + v.length / 2, v.s - v.length / 2
                if front > s0 - 0.5 and rear < s1 + 0.5:
                    return False
                if v.granted and rear < s1 + 0.5:  # it holds the junction and will pass here
                    return False
                d = s0 - front
                if 0 < d < v.v ** 2 / (2 * 2.5) + 1.0 + 1.5 * v.v:
                    return False
        return True

    def _ped_blocked(self, p: Pedestrian) -> bool:
        """Another pedestrian stands within PED_BLOCK_M ahead (in its walking direction)."""
        if p.phase in ("dwell", "stand") or p.seg >= len(p.path) - 1:
            return False
        d_head = p.path[p.seg + 1] - p.pos
        nrm = np.linalg.norm(d_head)
        if nrm < 1e-9:
            return False
        d_head = d_head / nrm
        for o in self.peds:
            if o is p:
                continue
            rel = o.pos - p.pos
            d = float(np.linalg.norm(rel))
            if d < PED_BLOCK_M and rel @ d_head > 0.3 * d:
                return True
        return False

    def _despawn(self) -> None:
        keep = []
        for v in self.vehicles:
            if not v.is_ego and v.s - v.length / 2 > v.route.length - 1.0:
                v.done = True
                self.finished.append(v)
            else:
                keep.append(v)
        self.vehicles = keep

    def _spawn(self, t_s: float) -> None:
        self.step_index += 1
        p = self.cfg.vehicle_spawn_rate_hz * self.cfg.sim_dt_s
        for entry in self.town.entry_lanes:
            if self.rng.random() >= p:
                continue
            veh, ex = draw_vehicle(self.rng, self.cfg, self.town, self.next_iid, entry, None, t_s)
            if free_at(self.vehicles, veh.route, veh.s, veh.length / 2, 10.0 + veh.v * 1.5):
                self.vehicles.append(veh)
                self.extras[veh.iid] = ex
                self.first_step[veh.iid] = self.step_index
                self.next_iid += 1
