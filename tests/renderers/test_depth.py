"""Depth is metres along the optical axis: checked against faces at known distances."""
import numpy as np

from renderers.sample_world import make_agent
from renderers.types import AgentKind, Building, StaticWorld

EGO = np.eye(4)


def _above_horizon(depth, cy):
    """A window of rows from 50 px above to 10 px below the horizon, columns 100-300."""
    return depth[int(cy) - 50:int(cy) + 10, 100:300]


def test_depth_of_building_faces_front_and_back(renderer, rig):
    # Front face at x = 29 m (CAM_FRONT at x = 1.701): z = 27.299 m everywhere on the face, also
    # off-centre (z, not ray length). Back face at x = -24 m (CAM_BACK at x = 0.028): z = 24.028 m.
    world = StaticWorld(buildings=[Building(np.array([30.0, 0.0]), (2.0, 60.0), 0.0, 10.0),
                                   Building(np.array([-25.0, 0.0]), (2.0, 60.0), 0.0, 10.0)])
    renderer.set_scene(world, [])
    frames = renderer.render(EGO, [])
    # (the ground meets the faces about 17 px below the horizon)
    front = _above_horizon(frames[0].depth, rig["CAM_FRONT"].K[1, 2])
    back = _above_horizon(frames[3].depth, rig["CAM_BACK"].K[1, 2])
    np.testing.assert_allclose(front, 27.299, rtol=0.01)
    np.testing.assert_allclose(back, 24.028, rtol=0.01)
    assert abs(np.median(front) - 27.299) < 0.05
    assert (frames[0].depth[0] == 0).all()  # sky above: nothing hit


def test_depth_of_agent_face_and_ids(renderer, flat_world):
    # Bus rear 20 m ahead of CAM_FRONT: lamps at 20.00 m, rear window 20.02 m, body 20.03 m.
    bus = make_agent(7, AgentKind.BUS, 1.701 + 20.0 + 5.75, 0.016, 0.0)
    renderer.set_scene(flat_world, [bus])
    f = renderer.render(EGO, [bus])[0]
    mask = f.instance == 7
    assert mask.sum() > 500
    rear = mask & (f.depth < 21.0)
    np.testing.assert_allclose(f.depth[rear], 20.0, rtol=0.01)
    # From 1.5 m high the bus top is not seen: apart from the wheels under the body (>= 22.3 m),
    # every bus pixel is on the rear face.
    assert rear.sum() > 0.9 * mask.sum()
    assert (f.depth[mask & ~rear] > 22.2).all()
