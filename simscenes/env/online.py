"""Cue states and agent snapshots computed as the episode runs (no look into the future).

`simscenes generate` derives every cue after simulating the whole scene, so its indicator comes on
exactly `signal_lead_s` before the manoeuvre starts. In closed loop the future depends on the
policy, so here an indicator is switched on when the manoeuvre is due within `signal_lead_s`:

    junction route: (decision_s - s) / max(v, 0.5 m/s) <= signal_lead_s   (or already decided)
    arterial lane change: lc_plan_t_s - t <= signal_lead_s

and off when the manoeuvre ends (a faked signal: 2 s after the decision point, as in
`signal_window`). Blinking, brake lights, pedestrians' heads, noise and ambiguity follow the same
functions as `simscenes generate` (simscenes.cues, simscenes.scene's AgentState builders).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simscenes.agents.population import StaticAgent
from simscenes.agents.vehicles import Vehicle
from simscenes.agents.world import World
from simscenes.config import WorldConfig
from simscenes.cues import SIGNAL_SIDE, CueState, TurnSignal, blink_lit
from simscenes.scene import (AgentState, IntentRecord, pedestrian_state, static_intent, static_state,
                             vehicle_state)

EPS = 1e-6  # simulation times are sums of 0.1 s steps


@dataclass
class SignalSwitch:
    """One vehicle's indicator switch: when it went on [s] (None: not yet)."""

    t_on_s: float | None = None


def planned_side(v: Vehicle, fake_side: TurnSignal) -> TurnSignal:
    """The side the driver will signal: the intent's, or for a noisy driver the lie (signal_window)."""
    side = SIGNAL_SIDE.get(v.intent, TurnSignal.OFF)
    if v.noisy:
        side = TurnSignal.OFF if side is not TurnSignal.OFF else fake_side
    return side


def online_vehicle_cue(cfg: WorldConfig, v: Vehicle, t_s: float, accel: float, switch: SignalSwitch,
                       phase: float, fake_side: TurnSignal) -> CueState:
    """Vehicle v's cue at time t_s; updates its `switch` (rules in the module docstring)."""
    side = planned_side(v, fake_side)
    lead = cfg.cues.signal_lead_s
    if side is not TurnSignal.OFF and switch.t_on_s is None:
        if v.decision_t_s is not None:
            eta = 0.0
        elif v.route.decision_s is not None:
            eta = (v.route.decision_s - v.s) / max(v.v, 0.5)
        elif v.lc_plan_t_s is not None:
            eta = v.lc_plan_t_s - t_s
        else:
            eta = np.inf
        if eta <= lead + EPS:
            switch.t_on_s = t_s
    active = side is not TurnSignal.OFF and switch.t_on_s is not None
    if active and v.decision_t_s is not None:
        end = v.decision_t_s + 2.0 if v.intent == "straight" else v.manoeuvre_end_t_s
        active = end is None or t_s < max(end, v.decision_t_s) - EPS
    lit = active and bool(blink_lit(t_s, switch.t_on_s, cfg.cues.blink_period_s, cfg.cues.blink_duty, phase))
    brake = accel < -cfg.cues.brake_decel_mps2 or v.v < cfg.cues.stopped_speed_mps
    amb_kind = v.route.decision_s is not None or v.lc_plan_t_s is not None
    return CueState(turn_signal=side if active else TurnSignal.OFF, indicator_lit=lit, brake=bool(brake),
                    intent=v.intent, ambiguous=bool(amb_kind and v.decision_t_s is None))


@dataclass
class OnlineCues:
    """Per-episode cue state: indicator switches and pedestrians' head-jitter streams."""

    seed: int
    switches: dict[int, SignalSwitch] = field(default_factory=dict)
    jitter: dict[int, np.random.Generator] = field(default_factory=dict)
    signalled: set = field(default_factory=set)

    def snapshot(self, world: World, statics: list[StaticAgent], t_s: float) -> list[AgentState]:
        """Every agent but the ego now, sorted by instance id, with its cue state."""
        cfg, dt = world.cfg, world.cfg.sim_dt_s
        out = []
        for v in world.vehicles:
            if v.is_ego:
                continue
            row = v.hist[-1]
            prev = v.hist[-2] if len(v.hist) > 1 else row
            vel = (np.array(row[1:3]) - np.array(prev[1:3])) / dt  # backward difference [m/s]
            ex = world.extras[v.iid]
            cue = online_vehicle_cue(cfg, v, t_s, float(prev[5]), self.switches.setdefault(v.iid, SignalSwitch()),
                                     ex.phase, ex.fake_side)
            if cue.turn_signal is not TurnSignal.OFF:
                self.signalled.add(v.iid)
            out.append(vehicle_state(cfg, v, np.array(row[1:3]), float(row[3]), float(row[4]), vel, cue))
        for p in world.peds:
            row = p.hist[-1]
            prev = p.hist[-2] if len(p.hist) > 1 else row
            vel = (np.array(row[1:3]) - np.array(prev[1:3])) / dt
            rng = self.jitter.setdefault(p.iid, np.random.default_rng(np.random.SeedSequence([self.seed, 11, p.iid])))
            jit = float(rng.uniform(-cfg.cues.head_yaw_jitter_rad, cfg.cues.head_yaw_jitter_rad))
            amb = p.decision_t_s is None or t_s < p.decision_t_s - EPS
            out.append(pedestrian_state(cfg, p, np.array(row[1:3]), float(row[3]), float(row[4]), row[5], vel,
                                        jit, bool(amb)))
        out.extend(static_state(a) for a in statics)
        out.sort(key=lambda a: a.instance_id)
        return out

    def intents(self, world: World, statics: list[StaticAgent], us) -> dict[int, IntentRecord]:
        """IntentRecord per instance at the end of the episode; us(t_s) -> timestamp [us] or None."""
        out = {}
        for v in world.vehicles + world.finished:
            if not v.is_ego:
                out[v.iid] = IntentRecord(v.intent, v.iid in self.signalled, v.noisy, us(v.decision_t_s))
        for p in world.peds:
            out[p.iid] = IntentRecord(p.intent, True, p.noisy, us(p.decision_t_s))
        for a in statics:
            out[a.iid] = static_intent(a)
        return out
