"""Towns: lane graphs on highway-env's RoadNetwork with sidewalks, crosswalks and scenery."""
from __future__ import annotations

from simscenes.town.arterial import build_arterial
from simscenes.town.intersection import build_intersection, build_tjunction
from simscenes.town.roundabout import build_roundabout
from simscenes.town.town import Town

TOWN_BUILDERS = ("intersection", "tjunction", "roundabout", "arterial")


def build_town(kind: str, seed: int, name: str | None = None) -> Town:
    """Build a town of `kind` ("intersection", "tjunction", "roundabout", "arterial") from `seed`."""
    name = name or f"simtown-{kind}-{seed}"
    if kind == "intersection":
        return build_intersection(name, seed)
    if kind == "tjunction":
        return build_tjunction(name, seed)
    if kind == "roundabout":
        return build_roundabout(name, seed)
    if kind == "arterial":
        return build_arterial(name, seed)
    raise ValueError(f"unknown town kind {kind!r}; choose from {', '.join(TOWN_BUILDERS)}")


__all__ = ["Town", "build_town", "TOWN_BUILDERS"]
