"""Projection: every camera sees each agent inside that agent's projected 3D box, never behind it,
and a box in full view is covered by its agent (a box drawn too large would contain it too)."""
import math

import numpy as np
import shapely

from renderers.sample_world import make_agent
from renderers.types import AgentKind

EGO = np.eye(4)
KINDS = [AgentKind.CAR, AgentKind.TRUCK, AgentKind.PEDESTRIAN, AgentKind.BUS, AgentKind.CONE, AgentKind.CAR,
         AgentKind.BICYCLE, AgentKind.BARRIER, AgentKind.PARKED_CAR, AgentKind.PEDESTRIAN, AgentKind.CAR, AgentKind.TRUCK]


def ring_agents(radius=14.0):
    """12 agents on a ring around the rig centre, every 30 deg, each with its own yaw."""
    agents = []
    for k, kind in enumerate(KINDS):
        ang = math.radians(15 + 30 * k)
        x, y = 0.9 + radius * math.cos(ang), radius * math.sin(ang)
        agents.append(make_agent(k + 1, kind, x, y, yaw=0.4 * k, head_yaw=0.3))
    return agents


def box_corners(a):
    w, l, h = a.size_wlh
    c, s = math.cos(a.yaw), math.sin(a.yaw)
    pts = []
    for dx in (-l / 2, l / 2):
        for dy in (-w / 2, w / 2):
            for dz in (-h / 2, h / 2):
                pts.append(a.translation + [c * dx - s * dy, s * dx + c * dy, dz])
    return np.array(pts)


def test_projection_all_six_cameras(renderer, flat_world, rig):
    agents = ring_agents()
    renderer.set_scene(flat_world, agents)
    frames = renderer.render(EGO, agents)
    assert [f.name for f in frames] == list(rig.names)
    checked = {name: 0 for name in rig.names}
    covered = 0
    boxy = (AgentKind.CAR, AgentKind.TRUCK, AgentKind.BUS, AgentKind.PARKED_CAR)  # fill their boxes' sides
    for cam, f in zip(rig, frames):
        assert f.rgb.shape == (225, 400, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (225, 400) and f.depth.dtype == np.float32
        assert f.instance.shape == (225, 400) and f.instance.dtype == np.int32
        for a in agents:
            uv, z = cam.project_ego(box_corners(a))
            ys, xs = np.nonzero(f.instance == a.instance_id)
            if (z < 0).all():
                assert len(xs) == 0, f"agent {a.instance_id} behind {cam.name} appears in it"
                continue
            if (z <= 0.5).any() or len(xs) == 0:
                continue  # straddles the camera plane, or outside the image
            hull = shapely.MultiPoint(uv).convex_hull.buffer(0.5)  # half a pixel of rasterisation
            inside = shapely.contains_xy(hull, xs + 0.5, ys + 0.5).mean()
            assert inside >= 0.95, f"{cam.name}: only {inside:.1%} of agent {a.instance_id} inside its box"
            checked[cam.name] += 1
            (x0, y0), (x1, y1) = uv.min(axis=0), uv.max(axis=0)
            if x0 >= 0 and y0 >= 0 and x1 <= f.instance.shape[1] and y1 <= f.instance.shape[0]:  # in full view
                tall = (ys.max() + 1 - ys.min()) / (y1 - y0)  # measured here: 0.90-0.99 for every kind
                assert tall >= 0.85, f"{cam.name}: agent {a.instance_id} spans {tall:.0%} of its box's height"
                if a.kind in boxy:  # measured: width 0.99-1.0, 66-89 % of the box's outline
                    wide, fill = (xs.max() + 1 - xs.min()) / (x1 - x0), len(xs) / hull.area
                    assert wide >= 0.85 and fill >= 0.5, f"{cam.name}: agent {a.instance_id} {wide:.0%} {fill:.0%}"
                    covered += 1
    # Every camera really saw agents (a wrong extrinsic would leave a camera empty or mismatched).
    assert all(n >= 2 for n in checked.values()), checked
    assert covered >= 5, covered


def test_agents_not_listed_are_hidden(renderer, flat_world):
    agents = ring_agents()
    renderer.set_scene(flat_world, agents)
    frames = renderer.render(EGO, agents[:3])
    seen = set(np.unique(np.concatenate([f.instance.ravel() for f in frames]))) - {0}
    assert seen <= {1, 2, 3} and seen


def test_front_camera_centre_pixel_and_left_right(renderer, flat_world, rig):
    # A bus 20 m straight ahead covers the principal point; a car 20 m ahead and 5 m left is on the left.
    bus = make_agent(1, AgentKind.BUS, 1.701 + 20 + 5.75, 0.016, 0.0)
    car = make_agent(2, AgentKind.CAR, 1.701 + 20, 5.0, 0.0)
    renderer.set_scene(flat_world, [bus, car])
    f = renderer.render(EGO, [bus, car])[0]
    K = rig["CAM_FRONT"].K
    assert f.instance[int(K[1, 2]), int(K[0, 2])] == 1
    xs = np.nonzero(f.instance == 2)[1]
    # expected column of the car's centre: cx - f * 4.984 / (20 - ~2.3 to the rear face) ~ 115
    assert xs.max() < K[0, 2] - 50
