"""Agent meshes: cars, trucks, buses, bicycles, pedestrians, cones and barriers, built with trimesh.

Every agent is a flat-shaded triangle soup in its own box frame: x forward (length), y left
(width), z up, origin at the box centre, so everything lies inside [-l/2, l/2] x [-w/2, w/2] x
[-h/2, h/2] (checked, and enforced by scaling, in `_fit_to_box`). Colours are per vertex, linear RGB.
Lamps are vertex groups of the vehicle mesh; the renderer recolours them from `LampState`. A lit
lamp's colour is above 1, so that after lighting it saturates like a light source whichever way it
faces; an unlit lamp is dark. Pedestrians carry a separate head mesh that the renderer turns by
`head_yaw`; its visible facing is a face with a nose and a cap whose brim points forward.
`cue_scale` (build_agent_asset) enlarges the cue parts, so that a user can sweep how many pixels a
cue covers: each cue lamp about its own centre, a pedestrian's whole head about its base (it stays
on the neck); everything else is untouched, and at 1 the meshes are the realistic ones bit for bit.
Vehicles are deliberately asymmetric front/back (bonnet and slanted windscreen at the front of a
car, truck cab at the front, bus windscreen and door at the front), because a detector cannot
learn heading from a symmetric box.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from renderers.rig import yaw_rotation
from renderers.types import AgentKind, AgentVisual, LampState

LAMP_GROUPS = ("headlight", "tail", "brake", "indicator_left", "indicator_right")
# Lamps that cue_scale enlarges: the cue lamps and the tail lights they share a cluster with
# (headlights are always on and tell nothing).
CUE_LAMP_GROUPS = ("tail", "brake", "indicator_left", "indicator_right")

# group -> (lit colour, unlit colour), linear RGB; lit values > 1 saturate (emissive look).
LAMP_COLORS = {
    "headlight": ((3.0, 3.0, 2.6), (0.30, 0.30, 0.32)),
    "tail": ((0.9, 0.02, 0.02), (0.10, 0.01, 0.01)),
    "brake": ((4.0, 0.25, 0.2), (0.10, 0.01, 0.01)),
    "indicator_left": ((4.0, 1.6, 0.0), (0.07, 0.04, 0.0)),
    "indicator_right": ((4.0, 1.6, 0.0), (0.07, 0.04, 0.0)),
}

GLASS = (0.05, 0.08, 0.12)
TYRE = (0.03, 0.03, 0.03)
SKIN = (0.75, 0.5, 0.35)


@dataclass
class TriangleSoup:
    """Flat-shaded triangles: positions (V, 3) [m], normals (V, 3), colors (V, 4); V = 3 * triangles.

    Attributes:
        groups: lamp group name -> (K,) vertex indices, for recolouring.
        parts: (start, stop) vertex ranges of the convex non-lamp parts (for silhouettes).
        lamp_parts: (start, stop, group) vertex ranges of the single lamps (one box each).
    """

    positions: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    groups: dict[str, np.ndarray] = field(default_factory=dict)
    parts: list[tuple[int, int]] = field(default_factory=list)
    lamp_parts: list[tuple[int, int, str]] = field(default_factory=list)


class SoupBuilder:
    """Accumulates trimesh parts into one `TriangleSoup` with a colour (and an optional group) each."""

    def __init__(self):
        self._pos, self._nrm, self._col, self.groups, self._n = [], [], [], {}, 0
        self.parts: list[tuple[int, int]] = []
        self.lamp_parts: list[tuple[int, int, str]] = []

    def add(self, mesh: trimesh.Trimesh, color, group: str | None = None) -> None:
        """Add `mesh` with one colour (RGB, linear); `group` marks lamp vertices."""
        tri = mesh.vertices[mesh.faces].reshape(-1, 3)
        nrm = np.repeat(mesh.face_normals, 3, axis=0)
        col = np.tile(np.array([*color[:3], 1.0]), (len(tri), 1))
        self._pos.append(tri), self._nrm.append(nrm), self._col.append(col)
        if group is not None:
            self.groups.setdefault(group, []).append(np.arange(self._n, self._n + len(tri)))
            self.lamp_parts.append((self._n, self._n + len(tri), group))
        else:
            self.parts.append((self._n, self._n + len(tri)))
        self._n += len(tri)

    def build(self) -> TriangleSoup:
        """The accumulated soup (float32 arrays)."""
        def cat(xs, d):
            return np.concatenate(xs).astype(np.float32) if xs else np.zeros((0, d), np.float32)

        groups = {g: np.concatenate(ix) for g, ix in self.groups.items()}
        return TriangleSoup(cat(self._pos, 3), cat(self._nrm, 3), cat(self._col, 4), groups, list(self.parts),
                            list(self.lamp_parts))


def box(x0, x1, y0, y1, z0, z1) -> trimesh.Trimesh:
    """Axis-aligned box between the given bounds [m]."""
    return trimesh.creation.box(bounds=[[x0, y0, z0], [x1, y1, z1]])


def hull(points) -> trimesh.Trimesh:
    """Convex hull of (N, 3) points."""
    return trimesh.convex.convex_hull(np.asarray(points, dtype=float))


def wheel(x, y, z, radius, width, sections=12) -> trimesh.Trimesh:
    """A wheel (cylinder along y) centred at (x, y, z)."""
    m = trimesh.creation.cylinder(radius=radius, height=width, sections=sections)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    m.apply_translation([x, y, z])
    return m


@dataclass
class AgentAsset:
    """What the renderer needs to draw one agent.

    Attributes:
        body: the agent's mesh in its box frame (vehicles include lamp groups).
        head: pedestrians' head (face, nose, cap) in a frame centred on the neck pivot, or None.
        head_pivot: (3,) neck pivot in the box frame [m].
    """

    body: TriangleSoup
    head: TriangleSoup | None = None
    head_pivot: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _lamps_front(b: SoupBuilder, l, w, z0, z1, thick=0.05):
    """Headlights and the two front indicators (corner blocks, visible from the front and side)."""
    fx = l / 2
    b.add(box(fx - thick, fx, -w / 2 + 0.18, -w / 2 + 0.18 + 0.32 * w / 1.9, z0, z1), (0, 0, 0), "headlight")
    b.add(box(fx - thick, fx, w / 2 - 0.18 - 0.32 * w / 1.9, w / 2 - 0.18, z0, z1), (0, 0, 0), "headlight")
    b.add(box(fx - 0.16, fx, w / 2 - 0.16, w / 2, z0, z1), (0, 0, 0), "indicator_left")
    b.add(box(fx - 0.16, fx, -w / 2, -w / 2 + 0.16, z0, z1), (0, 0, 0), "indicator_right")


def _lamps_rear(b: SoupBuilder, l, w, z0, z1, thick=0.05, high_brake_z=None):
    """Tail lights, brake lights (plus an optional centre high brake light) and rear indicators."""
    rx = -l / 2
    zm = (z0 + z1) / 2
    b.add(box(rx, rx + thick, w / 2 - 0.45, w / 2 - 0.17, zm, z1), (0, 0, 0), "tail")
    b.add(box(rx, rx + thick, -w / 2 + 0.17, -w / 2 + 0.45, zm, z1), (0, 0, 0), "tail")
    b.add(box(rx, rx + thick, w / 2 - 0.45, w / 2 - 0.17, z0, zm), (0, 0, 0), "brake")
    b.add(box(rx, rx + thick, -w / 2 + 0.17, -w / 2 + 0.45, z0, zm), (0, 0, 0), "brake")
    if high_brake_z is not None:
        b.add(box(rx, rx + thick, -0.25, 0.25, high_brake_z - 0.04, high_brake_z + 0.04), (0, 0, 0), "brake")
    b.add(box(rx, rx + 0.16, w / 2 - 0.16, w / 2, z0, z1), (0, 0, 0), "indicator_left")
    b.add(box(rx, rx + 0.16, -w / 2, -w / 2 + 0.16, z0, z1), (0, 0, 0), "indicator_right")


def _wheels(b: SoupBuilder, xs, w, h, radius):
    for x in xs:
        for side in (1, -1):
            b.add(wheel(x, side * (w / 2 - 0.14), -h / 2 + radius, radius, 0.26), TYRE)


def car_soup(w, l, h, color) -> TriangleSoup:
    """A car: long bonnet, slanted windscreen, glass cabin set rearwards, roof, boot, four wheels."""
    b, r, e = SoupBuilder(), min(0.33, 0.22 * h), 0.03  # e: body inset so lamps protrude
    zb0, zb1 = -h / 2 + 0.55 * r, -h / 2 + 0.55 * h
    b.add(box(-l / 2 + e, l / 2 - e, -w / 2 + e, w / 2 - e, zb0, zb1), color)
    cw, zt = w / 2 - 0.12, h / 2
    cabin = [[0.18 * l, s * cw, zb1] for s in (1, -1)] + [[-0.36 * l, s * cw, zb1] for s in (1, -1)]
    cabin += [[-0.02 * l, s * (cw - 0.1), zt - 0.06] for s in (1, -1)] + [[-0.30 * l, s * (cw - 0.1), zt - 0.06] for s in (1, -1)]
    b.add(hull(cabin), GLASS)
    b.add(box(-0.30 * l, -0.02 * l, -(cw - 0.12), cw - 0.12, zt - 0.06, zt), color)  # roof
    _wheels(b, (0.31 * l, -0.31 * l), w, h, r)
    zl0, zl1 = zb1 - 0.22, zb1 - 0.06
    _lamps_front(b, l, w, zl0, zl1)
    _lamps_rear(b, l, w, zl0, zl1, high_brake_z=zb1 + 0.05)
    return b.build()


def truck_soup(w, l, h, color) -> TriangleSoup:
    """A truck: tall cab with a big windscreen at the front, a gap, a long cargo box, three axles."""
    b, r, e = SoupBuilder(), min(0.5, 0.16 * h), 0.03
    cab_len = min(2.3, 0.3 * l)
    x_cab = l / 2 - cab_len
    z0 = -h / 2 + 0.7 * r
    zw = -0.02 * h  # windscreen bottom: the cab's upper half is set back behind the glass
    b.add(box(x_cab, l / 2 - e, -w / 2 + e, w / 2 - e, z0, zw), color)
    b.add(box(x_cab, l / 2 - 0.3, -w / 2 + e, w / 2 - e, zw, 0.32 * h), color)
    b.add(box(l / 2 - 0.3, l / 2 - 0.22, -w / 2 + 0.1, w / 2 - 0.1, zw, 0.28 * h), GLASS)  # windscreen
    b.add(box(x_cab + 0.3, l / 2 - 0.5, -w / 2 + 0.01, w / 2 - 0.01, zw + 0.1, 0.25 * h), GLASS)  # side windows
    b.add(box(-l / 2 + e, x_cab - 0.25, -w / 2 + e, w / 2 - e, z0, h / 2), (0.85, 0.85, 0.82))  # cargo
    b.add(box(-l / 2 + e, l / 2 - e, -w / 2 + 0.25, w / 2 - 0.25, -h / 2 + r, z0), (0.1, 0.1, 0.1))  # chassis
    _wheels(b, (l / 2 - 0.55 * cab_len, -l / 2 + 1.0, -l / 2 + 2.2), w, h, r)
    _lamps_front(b, l, w, z0 + 0.1, z0 + 0.32)
    _lamps_rear(b, l, w, z0 + 0.05, z0 + 0.35)
    return b.build()


def bus_soup(w, l, h, color) -> TriangleSoup:
    """A bus: long box, window band on both sides, tall windscreen and a door at the front right."""
    b, r, e = SoupBuilder(), min(0.5, 0.15 * h), 0.03
    z0 = -h / 2 + 0.7 * r
    b.add(box(-l / 2 + e, l / 2 - e, -w / 2 + e, w / 2 - e, z0, h / 2), color)
    b.add(box(-l / 2 + 0.4, l / 2 - 0.4, -w / 2, w / 2, 0.0, 0.38 * h), GLASS)  # side window band
    b.add(box(l / 2 - 0.1, l / 2 - 0.02, -w / 2 + 0.12, w / 2 - 0.12, -0.22 * h, 0.42 * h), GLASS)  # windscreen
    b.add(box(-l / 2 + 0.02, -l / 2 + 0.1, -w / 2 + 0.3, w / 2 - 0.3, 0.12 * h, 0.38 * h), GLASS)  # small rear window
    b.add(box(l / 2 - 1.6, l / 2 - 0.6, -w / 2, -w / 2 + 0.04, z0 + 0.1, 0.38 * h), (0.15, 0.15, 0.15))  # door
    b.add(box(l / 2 - 0.1, l / 2 - 0.02, -0.5, 0.5, 0.43 * h, 0.48 * h), (0.95, 0.6, 0.1))  # route sign
    _wheels(b, (l / 2 - 2.4, -l / 2 + 2.8), w, h, r)
    _lamps_front(b, l, w, z0 + 0.12, z0 + 0.35)
    _lamps_rear(b, l, w, z0 + 0.12, z0 + 0.45)
    return b.build()


def bicycle_soup(w, l, h, color) -> TriangleSoup:
    """A bicycle with a rider: two wheels, frame, rider torso and helmeted head (looks forward)."""
    b, r = SoupBuilder(), min(0.33, l / 4.2)
    for x in (l / 2 - r, -l / 2 + r):
        b.add(wheel(x, 0.0, -h / 2 + r, r, 0.05, sections=16), TYRE)
    zf = -h / 2 + 1.6 * r
    b.add(hull([[l / 2 - r, -0.03, -h / 2 + r], [-l / 2 + r, -0.03, -h / 2 + r],
                [0.05 * l, -0.03, zf], [l / 2 - r, 0.03, -h / 2 + r], [0.05 * l, 0.03, zf]]), color)
    b.add(box(-0.15 * l, 0.05 * l, -0.15, 0.15, zf, zf + 0.55 * (h / 2 - zf)), (0.2, 0.3, 0.6))  # torso
    b.add(box(0.05 * l, 0.15 * l, -0.06, 0.06, zf + 0.45 * (h / 2 - zf), h / 2 - 0.2), SKIN)  # face
    b.add(box(-0.08 * l, 0.1 * l, -0.1, 0.1, h / 2 - 0.2, h / 2), (0.9, 0.9, 0.1))  # helmet
    return b.build()


def pedestrian_soups(w, l, h, color) -> tuple[TriangleSoup, TriangleSoup, np.ndarray]:
    """Pedestrian body (legs, torso, arms) and head (face, nose, cap with a forward brim) + neck pivot."""
    b = SoupBuilder()
    hw = min(w, l) / 2  # the head and brim stay inside this radius for any head yaw
    z_hip, z_neck = -h / 2 + 0.47 * h, -h / 2 + 0.82 * h
    for s in (1, -1):
        b.add(box(-0.07, 0.07, s * 0.02, s * 0.15, -h / 2, z_hip), (0.15, 0.15, 0.3))  # legs
        b.add(box(-0.05, 0.05, s * 0.2, s * 0.27, z_hip + 0.05, z_neck - 0.02), color)  # arms
    b.add(box(-0.11, 0.11, -0.2, 0.2, z_hip, z_neck), color)  # torso
    b.add(box(0.06, 0.12, -0.1, 0.1, z_hip + 0.2, z_neck - 0.05), (0.95, 0.95, 0.95))  # shirt front
    hb = SoupBuilder()
    rad = min(0.11, 0.12 * h)
    zc = rad + 0.02
    head = trimesh.creation.icosphere(subdivisions=1, radius=rad)
    head.apply_translation([0, 0, zc])
    hb.add(head, SKIN)
    hb.add(box(rad - 0.02, rad + 0.05, -0.025, 0.025, zc - 0.03, zc + 0.01), (0.9, 0.35, 0.3))  # nose
    hb.add(box(-rad, rad, -rad, rad, zc + 0.45 * rad, zc + rad + 0.03), (0.1, 0.1, 0.1))  # cap
    hb.add(box(rad, min(rad + 0.13, hw - 0.01), -0.7 * rad, 0.7 * rad, zc + 0.45 * rad, zc + 0.55 * rad + 0.02),
           (0.8, 0.1, 0.1))  # brim: points forward, red so it reads from behind too
    pivot = np.array([0.0, 0.0, z_neck])
    return b.build(), hb.build(), pivot


def cone_soup(w, l, h, color) -> TriangleSoup:
    """A traffic cone: square base, orange cone with a white band."""
    b = SoupBuilder()
    b.add(box(-l / 2, l / 2, -w / 2, w / 2, -h / 2, -h / 2 + 0.04), (0.1, 0.1, 0.1))
    cone = trimesh.creation.cone(radius=0.4 * min(w, l), height=h - 0.04, sections=12)
    cone.apply_translation([0, 0, -h / 2 + 0.04])
    b.add(cone, (1.0, 0.35, 0.0))
    band = trimesh.creation.cylinder(radius=0.24 * min(w, l), height=0.08, sections=12)
    band.apply_translation([0, 0, 0.1 * h])
    b.add(band, (0.95, 0.95, 0.95))
    return b.build()


def barrier_soup(w, l, h, color) -> TriangleSoup:
    """A road barrier: two feet and a red/white striped board along the box length."""
    b = SoupBuilder()
    for x in (-l / 2 + 0.1, l / 2 - 0.1):
        b.add(box(x - 0.05, x + 0.05, -w / 2, w / 2, -h / 2, -h / 2 + 0.05), (0.2, 0.2, 0.2))
        b.add(box(x - 0.04, x + 0.04, -0.03, 0.03, -h / 2, h / 2 - 0.02), (0.3, 0.3, 0.3))
    n = 5
    for i in range(n):
        x0 = -l / 2 + i * l / n
        b.add(box(x0, x0 + l / n, -0.04, 0.04, h / 2 - 0.35 * h, h / 2), (0.9, 0.05, 0.05) if i % 2 else (0.95,) * 3)
    return b.build()


def _fit_to_box(soup: TriangleSoup, w, l, h) -> TriangleSoup:
    """Scale about the box centre (per axis, only ever shrinking) so all vertices lie in the box."""
    half = np.array([l, w, h]) / 2
    extent = np.abs(soup.positions).max(axis=0) if len(soup.positions) else half
    scale = np.minimum(1.0, half / np.maximum(extent, 1e-9))
    if np.any(scale < 1.0):
        soup.positions = (soup.positions * scale).astype(np.float32)
    return soup


_VEHICLE_BUILDERS = {
    AgentKind.CAR: car_soup,
    AgentKind.PARKED_CAR: car_soup,
    AgentKind.TRUCK: truck_soup,
    AgentKind.BUS: bus_soup,
    AgentKind.BICYCLE: bicycle_soup,
    AgentKind.CONE: cone_soup,
    AgentKind.BARRIER: barrier_soup,
}


def _scaled_about(points: np.ndarray, centre: np.ndarray, s: float) -> np.ndarray:
    """(N, 3) float32 points scaled by `s` about `centre` (3,)."""
    return ((points.astype(np.float64) - centre) * s + centre).astype(np.float32)


def scale_cue_lamps(soup: TriangleSoup, s: float) -> TriangleSoup:
    """A copy of `soup` with every CUE_LAMP_GROUPS lamp scaled by `s` about its own box centre."""
    positions = soup.positions.copy()
    for start, stop, group in soup.lamp_parts:
        if group in CUE_LAMP_GROUPS:
            p = soup.positions[start:stop]
            positions[start:stop] = _scaled_about(p, (p.min(axis=0) + p.max(axis=0)) / 2.0, s)
    return TriangleSoup(positions, soup.normals, soup.colors, soup.groups, soup.parts, soup.lamp_parts)


def scale_head(head: TriangleSoup, s: float) -> TriangleSoup:
    """A copy of the head soup scaled by `s` about its base (on the neck axis, at its lowest point)."""
    # About the base, not the sphere centre: a larger head grows upwards and stays on the neck
    # instead of sinking into the torso.
    base = np.array([0.0, 0.0, float(head.positions[:, 2].min())])
    return TriangleSoup(_scaled_about(head.positions, base, s), head.normals, head.colors, head.groups,
                        head.parts, head.lamp_parts)


def build_agent_asset(kind: AgentKind, size_wlh, color, cue_scale: float = 1.0) -> AgentAsset:
    """The mesh(es) of one agent of `kind` and box size (w, l, h) [m]; cue parts scaled by `cue_scale`."""
    w, l, h = (float(v) for v in size_wlh)
    if min(w, l, h) <= 0:
        raise ValueError(f"agent box size must be positive, got {size_wlh}")
    if not (np.isfinite(cue_scale) and cue_scale > 0):
        raise ValueError(f"cue_scale must be a finite number > 0, got {cue_scale}")
    asset = _realistic_asset(kind, w, l, h, color)
    if cue_scale == 1.0:  # the realistic meshes, untouched (bit for bit)
        return asset
    # Scaled after fitting into the box, so that a larger cue never shrinks the rest of the agent;
    # it may stick out of the box instead.
    if asset.head is not None:
        return AgentAsset(body=asset.body, head=scale_head(asset.head, cue_scale), head_pivot=asset.head_pivot)
    return AgentAsset(body=scale_cue_lamps(asset.body, cue_scale))


def _realistic_asset(kind: AgentKind, w: float, l: float, h: float, color) -> AgentAsset:
    """The agent's meshes at their realistic size, inside the box (w, l, h) [m]."""
    if kind is AgentKind.PEDESTRIAN:
        body, head, pivot = pedestrian_soups(w, l, h, color)
        body = _fit_to_box(body, w, l, h)
        # The head turns about the pivot: keep its radius inside the box's smaller half extent.
        radius = np.linalg.norm(head.positions[:, :2], axis=1).max()
        s = min(1.0, (min(w, l) / 2) / radius)
        top = (h / 2 - pivot[2]) / max(head.positions[:, 2].max(), 1e-9)
        head.positions = (head.positions * np.array([s, s, min(1.0, top)])).astype(np.float32)
        return AgentAsset(body=body, head=head, head_pivot=pivot)
    return AgentAsset(body=_fit_to_box(_VEHICLE_BUILDERS[kind](w, l, h, color), w, l, h))


def lamp_colors(soup: TriangleSoup, lamps: LampState | None) -> np.ndarray:
    """(V, 4) vertex colours of `soup` with its lamp groups lit per `lamps` (None: all dark)."""
    colors = soup.colors.copy()
    lit = {
        "headlight": lamps is not None and lamps.headlights_on,
        "tail": lamps is not None and lamps.headlights_on,
        "brake": lamps is not None and lamps.brake_lit,
        "indicator_left": lamps is not None and lamps.left_indicator_lit,
        "indicator_right": lamps is not None and lamps.right_indicator_lit,
    }
    for group, sl in soup.groups.items():
        on, off = LAMP_COLORS[group]
        colors[sl, :3] = on if lit[group] else off
    return colors


def agent_pose(agent: AgentVisual) -> np.ndarray:
    """(4, 4) box frame -> global transform of an agent (box centre at its translation)."""
    T = np.eye(4)
    T[:3, :3] = yaw_rotation(float(agent.yaw))
    T[:3, 3] = np.asarray(agent.translation, dtype=float)
    return T


def head_pose(T_global_box: np.ndarray, pivot: np.ndarray, agent: AgentVisual, hide_cues: bool) -> np.ndarray:
    """(4, 4) head frame -> global: at the neck pivot, turned by head_yaw (0 when cues are hidden)."""
    T = T_global_box.copy()
    T[:3, 3] = T_global_box[:3, :3] @ pivot + T_global_box[:3, 3]
    T[:3, :3] = T_global_box[:3, :3] @ yaw_rotation(0.0 if hide_cues else float(agent.head_yaw))
    return T
