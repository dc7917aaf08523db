"""World configuration: frozen dataclasses and the named presets (mini, small, default).

Only scalars, tuples and enums so that a config is hashable and serialises to JSON as it is.
`PRESETS` maps a preset name to its WorldConfig; the writer applies field overrides with
`dataclasses.replace`, so the fields a user typically changes (scene length, cue noise, counts)
live at the top level.
"""
from __future__ import annotations

from dataclasses import dataclass, field

TOWN_KINDS = ("intersection", "tjunction", "roundabout", "arterial")


@dataclass(frozen=True)
class CueConfig:
    """How visual cues behave.

    Attributes:
        blink_period_s: turn-indicator blink period [s]; 0.8 s is not a divisor of the 0.5 s keyframe
            step, so the lit/dark pattern is not phase-locked to the keyframes.
        blink_duty: fraction of a period the indicator is lit, in (0, 1).
        signal_lead_s: the indicator is switched on this long before the manoeuvre starts [s].
        brake_decel_mps2: brake lights are lit while decelerating harder than this [m/s^2], or stopped.
        stopped_speed_mps: below this speed a vehicle counts as stopped (brake held) [m/s].
        wait_head_yaw_rad: how far a waiting pedestrian turns its head towards the traffic [rad].
        head_yaw_jitter_rad: uniform jitter on head yaws [rad].
    """

    blink_period_s: float = 0.8
    blink_duty: float = 0.55
    signal_lead_s: float = 3.0
    brake_decel_mps2: float = 0.8
    stopped_speed_mps: float = 0.3
    wait_head_yaw_rad: float = 1.3
    head_yaw_jitter_rad: float = 0.15

    def __post_init__(self):
        if not 0.0 < self.blink_duty < 1.0:
            raise ValueError(f"blink_duty must be in (0, 1), got {self.blink_duty}")
        if self.blink_period_s <= 0 or self.signal_lead_s < 0:
            raise ValueError("blink_period_s must be > 0 and signal_lead_s >= 0")


@dataclass(frozen=True)
class WorldConfig:
    """Everything that shapes a simulated scene (the town is built from `town_kinds` and a seed).

    Attributes:
        num_keyframes: keyframes per scene (2 Hz); 40 = 20 s like nuScenes.
        keyframe_interval_s: time between keyframes [s].
        sim_dt_s: simulation step [s] (10 Hz).
        tail_s: extra simulated time after the last keyframe [s], so that manoeuvres starting just after
            the scene still switch their indicators on inside it.
        town_kinds: town kinds a dataset cycles through.
        towns_per_kind: distinct towns (seeds) per kind in a dataset, like nuScenes' four maps.
        num_vehicles: moving vehicles placed at the start (more enter during the scene).
        vehicle_spawn_rate_hz: expected vehicles entering per entry lane per second.
        num_pedestrians: pedestrians (each walks to a crosswalk, then crosses or waits).
        num_parked: parked cars along kerbs.
        num_clutter: cones and barriers off the lanes.
        truck_share / bus_share: share of moving vehicles that are trucks / buses.
        cue_noise: share of agents whose cue lies (signal then go straight, turn unsignalled,
            pedestrian looks the wrong way); 0 = cues always tell the truth.
        cues: cue timing and appearance.
        max_attempts: re-seeds of a scene whose boxes overlap before giving up.
    """

    num_keyframes: int = 40
    keyframe_interval_s: float = 0.5
    sim_dt_s: float = 0.1
    tail_s: float = 6.0
    town_kinds: tuple[str, ...] = TOWN_KINDS
    towns_per_kind: int = 2
    num_vehicles: int = 36
    vehicle_spawn_rate_hz: float = 0.08
    num_pedestrians: int = 12
    num_parked: int = 8
    num_clutter: int = 5
    truck_share: float = 0.1
    bus_share: float = 0.06
    cue_noise: float = 0.05
    cues: CueConfig = field(default_factory=CueConfig)
    max_attempts: int = 8

    def __post_init__(self):
        unknown = [k for k in self.town_kinds if k not in TOWN_KINDS]
        if unknown or not self.town_kinds:
            raise ValueError(f"unknown town kind(s) {unknown}; choose from {TOWN_KINDS}")
        steps = self.keyframe_interval_s / self.sim_dt_s
        if abs(steps - round(steps)) > 1e-9 or steps < 1:
            raise ValueError("keyframe_interval_s must be a whole number of sim_dt_s steps")
        if self.num_keyframes < 1:
            raise ValueError("num_keyframes must be >= 1")
        if not 0.0 <= self.cue_noise <= 1.0:
            raise ValueError(f"cue_noise must be in [0, 1], got {self.cue_noise}")
        if self.truck_share + self.bus_share > 1.0:
            raise ValueError("truck_share + bus_share must be <= 1")

    @property
    def steps_per_keyframe(self) -> int:
        """Simulation steps between two keyframes."""
        return int(round(self.keyframe_interval_s / self.sim_dt_s))

    @property
    def duration_s(self) -> float:
        """Time from the first to the last keyframe [s]."""
        return (self.num_keyframes - 1) * self.keyframe_interval_s


DEFAULT = WorldConfig()
SMALL = WorldConfig(num_vehicles=12, num_pedestrians=6, num_parked=4, num_clutter=3)
MINI = WorldConfig(num_vehicles=8, num_pedestrians=4, num_parked=3, num_clutter=2, towns_per_kind=1,
                   vehicle_spawn_rate_hz=0.04)
PRESETS = {"mini": MINI, "small": SMALL, "default": DEFAULT}
