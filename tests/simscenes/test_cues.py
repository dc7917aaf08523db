"""Cue timing and rules: blinking, signal windows, brake lights, pedestrian head yaw."""
import numpy as np
import pytest

from simscenes.config import CueConfig
from simscenes.cues import (CueState, TurnSignal, blink_lit, lamp_sides, pedestrian_head_rel, signal_window,
                            vehicle_cues)

CFG = CueConfig(blink_period_s=0.8, blink_duty=0.55, signal_lead_s=3.0, brake_decel_mps2=0.8,
                stopped_speed_mps=0.3, wait_head_yaw_rad=1.3)


def test_blink_period_and_duty():
    # lit while frac((t - t_on) / 0.8 + phase) < 0.55
    t = np.array([0.0, 0.43, 0.45, 0.79, 0.8, 1.23, 1.25])
    assert blink_lit(t, 0.0, 0.8, 0.55, 0.0).tolist() == [True, True, False, False, True, True, False]
    # phase 0.5 shifts the pattern by half a period
    assert blink_lit(np.array([0.0, 0.05, 0.3]), 0.0, 0.8, 0.55, 0.5).tolist() == [True, False, False]
    dense = np.arange(0.0, 80.0, 0.001)
    assert blink_lit(dense, 0.0, 0.8, 0.55, 0.3).mean() == pytest.approx(0.55, abs=1e-3)


def test_signal_window_truthful_and_noisy():
    assert signal_window("left", False, 10.0, 13.0, 3.0, TurnSignal.RIGHT) == (TurnSignal.LEFT, 7.0, 13.0)
    assert signal_window("lane_change_right", False, 5.0, 9.0, 3.0, TurnSignal.LEFT) == (TurnSignal.RIGHT, 2.0, 9.0)
    # a noisy turn is unsignalled; a noisy straight fakes a side, then switches off 2 s after the decision
    assert signal_window("right", True, 10.0, 13.0, 3.0, TurnSignal.LEFT)[0] is TurnSignal.OFF
    assert signal_window("straight", True, 10.0, None, 3.0, TurnSignal.LEFT) == (TurnSignal.LEFT, 7.0, 12.0)
    assert signal_window("straight", False, 10.0, None, 3.0, TurnSignal.LEFT)[0] is TurnSignal.OFF
    assert signal_window("left", False, None, None, 3.0, TurnSignal.LEFT)[0] is TurnSignal.OFF


def test_vehicle_cues_indicator_on_before_manoeuvre_and_brake():
    t = np.arange(12) * 0.5 + 5.0  # 5.0 .. 10.5
    accel = np.array([0.0, -0.5, -1.0, -2.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    speed = np.array([8.0, 7.5, 6.0, 4.0, 0.2, 0.0, 1.0, 3.0, 4.0, 4.5, 4.5, 4.5])
    cues = vehicle_cues(t, accel, speed, "left", False, 9.0, 10.0, True, CFG, 0.0, TurnSignal.RIGHT)
    on = [c.turn_signal is TurnSignal.LEFT for c in cues]
    # switched on at 9.0 - 3.0 = 6.0, off at the manoeuvre end 10.0
    assert on == [t_ >= 6.0 and t_ < 10.0 for t_ in t]
    lit = [c.indicator_lit for c in cues]
    assert lit == [bool(o and ((t_ - 6.0) / 0.8) % 1.0 < 0.55) for o, t_ in zip(on, t)]
    # brake: decelerating harder than 0.8 m/s^2, or stopped (< 0.3 m/s)
    assert [c.brake for c in cues] == [False, False, True, True, True, True, False, False, False, False, False, False]
    assert [c.ambiguous for c in cues] == [t_ < 9.0 for t_ in t]
    assert lamp_sides(cues[2]) == (cues[2].indicator_lit, False)


def test_hazard_lights_both_sides():
    assert lamp_sides(CueState(turn_signal=TurnSignal.HAZARD, indicator_lit=True)) == (True, True)
    assert lamp_sides(CueState(turn_signal=TurnSignal.HAZARD, indicator_lit=False)) == (False, False)


def test_pedestrian_head_rules():
    body = np.pi / 2  # facing north, across the road
    left_traffic = np.pi  # near-lane traffic comes from the west: on the pedestrian's left
    # walking: looks ahead
    assert pedestrian_head_rel("approach", "wait", False, body, left_traffic, CFG, 0.0) == 0.0
    # at the kerb: a crosser looks along the crossing, a waiter towards the traffic (left: +)
    assert pedestrian_head_rel("dwell", "cross", False, body, left_traffic, CFG, 0.05) == 0.05
    assert pedestrian_head_rel("dwell", "wait", False, body, left_traffic, CFG, 0.0) == pytest.approx(1.3)
    assert pedestrian_head_rel("stand", "wait", False, body, 0.0, CFG, 0.0) == pytest.approx(-1.3)
    # noise: the cue lies
    assert pedestrian_head_rel("dwell", "cross", True, body, left_traffic, CFG, 0.0) == pytest.approx(1.3)
    assert pedestrian_head_rel("dwell", "wait", True, body, left_traffic, CFG, 0.0) == 0.0
    # a crosser who has reached the far side looks ahead again
    assert pedestrian_head_rel("stand", "cross", False, body, left_traffic, CFG, 0.0) == 0.0
