"""One renderer per test process (an OSMesa context per process), shared by the renderer tests."""
import numpy as np
import pytest

from renderers.rig import nuscenes_rig
from renderers.types import StaticWorld


@pytest.fixture(scope="session")
def rig():
    return nuscenes_rig(0.25)


@pytest.fixture(scope="session")
def renderer(rig):
    from renderers.renderer import SixCameraRenderer

    r = SixCameraRenderer(rig)
    yield r
    r.close()


@pytest.fixture(scope="session")
def flat_world():
    """Only a ground plane: nothing occludes the agents."""
    return StaticWorld(ground_extent=(-120.0, -120.0, 120.0, 120.0))


EGO = np.eye(4)  # ego at the origin, heading +x
