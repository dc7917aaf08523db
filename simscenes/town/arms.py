"""Geometry of one straight road arm leaving a junction: road strip, sidewalks, markings, the
crosswalk next to the junction, the stop line and parking slots.

Arm frame (construction frame): u points away from the junction, n = u rotated +90 deg. Inbound lanes
(heading -u) lie on the +n side, outbound lanes on the -n side (right-hand traffic).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from simscenes.town.base import Crosswalk, Frame2D, KerbSpot, rect
from simscenes.town.scenery import RoadSide, marking, parking_slots

GAP_M = 0.5  # junction edge -> crosswalk
STOP_GAP_M = 1.0  # crosswalk -> stop line


@dataclass
class ArmGeometry:
    """What an arm adds to a town (global frame)."""

    roads: list = field(default_factory=list)
    sidewalks: list = field(default_factory=list)
    markings: list = field(default_factory=list)
    stop_lines: list = field(default_factory=list)
    crosswalks: list = field(default_factory=list)
    parking: list = field(default_factory=list)
    sides: list = field(default_factory=list)

    def extend(self, other: ArmGeometry) -> None:
        """Append another arm's geometry."""
        for name in ("roads", "sidewalks", "markings", "stop_lines", "crosswalks", "parking", "sides"):
            getattr(self, name).extend(getattr(other, name))


def arm_geometry(frame: Frame2D, u: np.ndarray, start: float, end: float, n_lanes: int, w: float, park: float,
                 side_w: float, cw: float, with_crossing: bool = True) -> ArmGeometry:
    """Geometry of an arm from `start` to `end` metres along u; the crosswalk starts GAP_M after `start`."""
    n = np.array([-u[1], u[0]])
    H = n_lanes * w + park
    g = ArmGeometry()
    mid, half = (start + end) / 2 * u, (end - start) / 2
    g.roads.append(frame.p(rect(mid, u, half, H)))
    for sgn in (1, -1):
        g.sidewalks.append(frame.p(rect(mid + sgn * (H + side_w / 2) * n, u, half, side_w / 2)))
        g.sides.append(RoadSide(frame.p(start * u + sgn * (H + side_w) * n), frame.v(u), frame.v(sgn * n), end - start))
        g.markings.append(marking(frame.p([start * u + sgn * n_lanes * w * n, end * u + sgn * n_lanes * w * n]),
                                  dashed=False))
        for i in range(1, n_lanes):
            g.markings.append(marking(frame.p([start * u + sgn * i * w * n, end * u + sgn * i * w * n]), dashed=True))
    g.markings.append(marking(frame.p([start * u, end * u]), dashed=False, color="yellow"))
    stop_along = start + GAP_M + cw + STOP_GAP_M
    if with_crossing:
        sl = frame.p([stop_along * u, stop_along * u + n_lanes * w * n])
        g.stop_lines.append(sl)
        g.markings.append(marking(sl, dashed=False, width_m=0.4))
        c_along = start + GAP_M + cw / 2
        g.crosswalks.append(Crosswalk(polygon=frame.p(rect(c_along * u, u, cw / 2, H)), centre=frame.p(c_along * u),
                                      across=frame.v(n), along=frame.v(u), half_length=H, width=cw,
                                      sidewalk_width=side_w, traffic_from=np.stack([frame.v(-u), frame.v(u)])))
    if park > 0:
        p_start = stop_along + 5.0
        for sgn, hd in ((1, -u), (-1, u)):
            base = p_start * u + sgn * (n_lanes * w + park / 2) * n
            yaw = float(np.arctan2(*frame.v(hd)[::-1]))
            for c, _ in parking_slots(base, u, 0.0, end - p_start - 6.0):
                g.parking.append(KerbSpot(frame.p(c), yaw, 6.0))
    return g
