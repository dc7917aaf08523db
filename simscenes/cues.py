"""Visual cues with their ground truth: turn signals, brake lights and pedestrian head yaw.

Cues are derived after the behaviour has been simulated and never feed back into it, so hiding them
(the renderer's `hide_cues`) changes nothing but the pixels. Knowing the whole simulated future also
lets the indicator come on exactly `signal_lead_s` before the manoeuvre starts, as a driver planning
the route would (CARLA derives it from the route's heading change to the junction exit; our route
intent is that same heading change, see simscenes.town.base.intent_of).

Blinking: lit(t) = frac((t - t_on) / period + phase) < duty, with a random phase per agent.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from simscenes.config import CueConfig


class TurnSignal(enum.Enum):
    """Indicator switch position (what the driver selected, not the instantaneous lamp)."""

    OFF = "off"
    LEFT = "left"
    RIGHT = "right"
    HAZARD = "hazard"


@dataclass(frozen=True)
class CueState:
    """Ground-truth cue state of one agent at one keyframe.

    Attributes:
        turn_signal: switch position.
        indicator_lit: the indicator lamp(s) are lit at this instant (blink phase applied).
        brake: brake lights lit.
        head_yaw: global yaw of the head [rad] (pedestrians; None otherwise).
        intent: the agent's intent (see IntentRecord).
        ambiguous: the intent is not yet readable from motion (before the manoeuvre starts).
    """

    turn_signal: TurnSignal = TurnSignal.OFF
    indicator_lit: bool = False
    brake: bool = False
    head_yaw: float | None = None
    intent: str = "static"
    ambiguous: bool = False


SIGNAL_SIDE = {"left": TurnSignal.LEFT, "right": TurnSignal.RIGHT, "lane_change_left": TurnSignal.LEFT,
               "lane_change_right": TurnSignal.RIGHT}


def blink_lit(t_s: np.ndarray, t_on_s: float, period_s: float, duty: float, phase: float) -> np.ndarray:
    """Whether a blinking lamp switched on at t_on_s is lit at times t_s (same shape)."""
    return np.mod((np.asarray(t_s) - t_on_s) / period_s + phase, 1.0) < duty


def signal_window(intent: str, noisy: bool, decision_t_s: float | None, end_t_s: float | None,
                  lead_s: float, fake_side: TurnSignal) -> tuple[TurnSignal, float, float]:
    """(side, t_on, t_off) of the indicator for one vehicle; side OFF means never signalled.

    Truthful: the intent's side from lead_s before the manoeuvre start until it ends. Noisy: a turn
    stays unsignalled; a straight drive shows `fake_side` as if it were to turn, then goes straight.
    """
    if decision_t_s is None:
        return TurnSignal.OFF, 0.0, 0.0
    side = SIGNAL_SIDE.get(intent, TurnSignal.OFF)
    if noisy:
        side = TurnSignal.OFF if side is not TurnSignal.OFF else fake_side
    end = end_t_s if end_t_s is not None else decision_t_s + 2.0
    if intent == "straight":
        end = decision_t_s + 2.0
    return side, decision_t_s - lead_s, max(end, decision_t_s)


def vehicle_cues(t_s: np.ndarray, accel: np.ndarray, speed: np.ndarray, intent: str, noisy: bool,
                 decision_t_s: float | None, end_t_s: float | None, ambiguous_kind: bool, cfg: CueConfig,
                 phase: float, fake_side: TurnSignal) -> list[CueState]:
    """Cue states of one vehicle at keyframe times t_s (K,), given its acceleration and speed there."""
    side, t_on, t_off = signal_window(intent, noisy, decision_t_s, end_t_s, cfg.signal_lead_s, fake_side)
    eps = 1e-6  # simulation times are sums of 0.1 s steps: compare with a tolerance
    active = (side is not TurnSignal.OFF) & (t_s >= t_on - eps) & (t_s < t_off - eps)
    lit = active & blink_lit(t_s, t_on, cfg.blink_period_s, cfg.blink_duty, phase)
    brake = (accel < -cfg.brake_decel_mps2) | (speed < cfg.stopped_speed_mps)
    out = []
    for k in range(len(t_s)):
        amb = bool(ambiguous_kind and (decision_t_s is None or t_s[k] < decision_t_s - eps))
        out.append(CueState(turn_signal=side if active[k] else TurnSignal.OFF, indicator_lit=bool(lit[k]),
                            brake=bool(brake[k]), head_yaw=None, intent=intent, ambiguous=amb))
    return out


def pedestrian_head_rel(phase: str, intent: str, noisy: bool, body_yaw: float, traffic_yaw: float,
                        cfg: CueConfig, jitter: float) -> float:
    """Head yaw relative to the body [rad].

    Walking: looks ahead. At the kerb (dwelling, or standing as a waiter): looks along the crossing
    (0) if it will cross, towards the approaching traffic if it will wait; a noisy pedestrian does
    the opposite.
    """
    if phase in ("approach", "cross", "depart") or (phase == "stand" and intent == "cross"):
        return jitter
    watch_traffic = (intent == "wait") != noisy
    if not watch_traffic:
        return jitter
    d = (traffic_yaw - body_yaw + np.pi) % (2 * np.pi) - np.pi
    return float(np.sign(d) if d != 0 else 1.0) * cfg.wait_head_yaw_rad + jitter


def lamp_sides(cue: CueState) -> tuple[bool, bool]:
    """(left lit, right lit) of the indicator lamps now."""
    if not cue.indicator_lit:
        return False, False
    if cue.turn_signal is TurnSignal.HAZARD:
        return True, True
    return cue.turn_signal is TurnSignal.LEFT, cue.turn_signal is TurnSignal.RIGHT
