"""What the renderer is given: static town geometry and the visual state of each agent.

The renderer knows nothing about behaviour: only meshes, poses, lamp states and head yaws.
All coordinates are in the global (map) frame: x east, y north, z up, metres; yaw about +z,
counter-clockwise, 0 along +x. Box sizes are (width, length, height) as in nuScenes.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class AgentKind(enum.Enum):
    """Which mesh an agent gets."""

    CAR = "car"
    TRUCK = "truck"
    BUS = "bus"
    BICYCLE = "bicycle"
    PEDESTRIAN = "pedestrian"
    PARKED_CAR = "parked_car"  # same mesh family as CAR, never lit
    CONE = "cone"
    BARRIER = "barrier"


@dataclass(frozen=True)
class LampState:
    """Instantaneous lamp state at one keyframe (blinking already applied by the simulator).

    Attributes:
        left_indicator_lit: both left amber indicators (front and rear) lit now.
        right_indicator_lit: both right amber indicators lit now.
        brake_lit: brake lights lit now.
        headlights_on: headlights and tail lights on (dim tail lights, bright brake lights).
    """

    left_indicator_lit: bool = False
    right_indicator_lit: bool = False
    brake_lit: bool = False
    headlights_on: bool = True


@dataclass(frozen=True)
class AgentVisual:
    """One agent as the renderer sees it at one keyframe.

    Attributes:
        instance_id: >= 1, unique within a scene and stable across its keyframes; it is the value
            written into the instance-id image.
        kind: which mesh.
        size_wlh: (3,) width, length, height [m] of the annotation box.
        translation: (3,) box centre in the global frame [m] (z = height / 2 on flat ground).
        yaw: heading [rad].
        color: (3,) body colour, RGB in [0, 1].
        lamps: lamp state (vehicles only; ignored for others).
        head_yaw: head yaw relative to the body [rad], 0 = looking forward (pedestrians only).
    """

    instance_id: int
    kind: AgentKind
    size_wlh: np.ndarray
    translation: np.ndarray
    yaw: float
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    lamps: LampState = LampState()
    head_yaw: float = 0.0


@dataclass(frozen=True)
class LaneMarking:
    """A painted line on the road.

    Attributes:
        points: (N, 2) polyline [m].
        dashed: dashed (lane divider) or solid (edge, centre line).
        color: "white" or "yellow".
        width_m: painted width [m].
    """

    points: np.ndarray
    dashed: bool
    color: str = "white"
    width_m: float = 0.15


@dataclass(frozen=True)
class Building:
    """A box-shaped building: footprint centre (2,), size (length along yaw, width) [m], yaw, height."""

    center: np.ndarray
    size_lw: tuple[float, float]
    yaw: float
    height: float
    color: tuple[float, float, float] = (0.7, 0.65, 0.6)


@dataclass(frozen=True)
class StaticWorld:
    """The town's static geometry, built into the render scene once per scene.

    Attributes:
        road_polygons: drivable area, list of (N, 2) simple polygons (asphalt at z = 0).
        sidewalk_polygons: list of (N, 2) polygons, raised kerbs (about 0.15 m).
        lane_markings: painted lines.
        crosswalks: list of (4, 2) rectangles; the renderer paints zebra stripes across them.
            The stripes run along the rectangle's first edge (points 0 -> 1).
        buildings: roadside buildings.
        trees: (T, 3) x, y, height [m].
        ground_extent: (xmin, ymin, xmax, ymax) of a grass/ground plane under everything [m].
    """

    road_polygons: list[np.ndarray] = field(default_factory=list)
    sidewalk_polygons: list[np.ndarray] = field(default_factory=list)
    lane_markings: list[LaneMarking] = field(default_factory=list)
    crosswalks: list[np.ndarray] = field(default_factory=list)
    buildings: list[Building] = field(default_factory=list)
    trees: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ground_extent: tuple[float, float, float, float] = (-200.0, -200.0, 200.0, 200.0)
