"""The tables that are the same in every dataset: category, attribute, visibility, sensor.

Names and visibility levels are nuScenes'; tokens are derived from the names so that every
dataset written here shares them.
"""
from __future__ import annotations

from renderers.rig import CAMERA_NAMES
from simscenes.writer.tokens import make_token

LIDAR_CHANNEL = "LIDAR_TOP"

CATEGORIES = {
    "vehicle.car": "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, SUVs.",
    "vehicle.truck": "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks.",
    "vehicle.bus.rigid": "Rigid bus.",
    "vehicle.bicycle": "Human or electric powered 2-wheeled vehicle designed to travel at lower speeds.",
    "human.pedestrian.adult": "Adult subcategory.",
    "movable_object.trafficcone": "All types of traffic cones.",
    "movable_object.barrier": "Temporary road barrier placed in the scene in order to redirect traffic.",
}

ATTRIBUTES = {
    "vehicle.moving": "Vehicle is moving.",
    "vehicle.stopped": "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    "vehicle.parked": "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    "cycle.with_rider": "There is a rider on the bicycle or motorcycle.",
    "cycle.without_rider": "There is NO rider on the bicycle or motorcycle.",
    "pedestrian.sitting_lying_down": "The human is sitting or lying down.",
    "pedestrian.standing": "The human is standing.",
    "pedestrian.moving": "The human is moving.",
}

# nuScenes' visibility bins: token, level, lower bound of the visible fraction.
VISIBILITY_LEVELS = (
    ("1", "v0-40", 0.0, "visibility of whole object is between 0 and 40%"),
    ("2", "v40-60", 0.4, "visibility of whole object is between 40 and 60%"),
    ("3", "v60-80", 0.6, "visibility of whole object is between 60 and 80%"),
    ("4", "v80-100", 0.8, "visibility of whole object is between 80 and 100%"),
)
VISIBILITY_TOKENS = tuple(v[0] for v in VISIBILITY_LEVELS)


def category_token(name: str) -> str:
    """Token of a category record."""
    return make_token("category", name)


def attribute_token(name: str) -> str:
    """Token of an attribute record."""
    return make_token("attribute", name)


def sensor_token(channel: str) -> str:
    """Token of a sensor record."""
    return make_token("sensor", channel)


def visibility_token(fraction: float) -> str:
    """nuScenes visibility bin ("1".."4") of a visible fraction in [0, 1]."""
    token = VISIBILITY_LEVELS[0][0]
    for tok, _level, lower, _desc in VISIBILITY_LEVELS:
        if fraction >= lower:
            token = tok
    return token


def category_table() -> list[dict]:
    """The category table."""
    return [{"token": category_token(n), "name": n, "description": d} for n, d in CATEGORIES.items()]


def attribute_table() -> list[dict]:
    """The attribute table."""
    return [{"token": attribute_token(n), "name": n, "description": d} for n, d in ATTRIBUTES.items()]


def visibility_table() -> list[dict]:
    """The visibility table."""
    return [{"description": d, "token": t, "level": lv} for t, lv, _lower, d in VISIBILITY_LEVELS]


def sensor_table() -> list[dict]:
    """The sensor table: six cameras and LIDAR_TOP."""
    rows = [{"token": sensor_token(c), "channel": c, "modality": "camera"} for c in CAMERA_NAMES]
    rows.append({"token": sensor_token(LIDAR_CHANNEL), "channel": LIDAR_CHANNEL, "modality": "lidar"})
    return rows
