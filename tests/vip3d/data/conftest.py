"""Fixtures of the vip3d data tests: the fake nuScenes-layout datasets (built once per session)."""
import shutil
import sys
from pathlib import Path

import pytest

# tests/vip3d is not a package (it would shadow the vip3d package): import the builder by path.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fake_nuscenes import make_fake_nuscenes  # noqa: E402


@pytest.fixture(scope="session")
def fake_root(tmp_path_factory) -> Path:
    """2 scenes x 6 samples, 200x112 images; read-only, copy it (``fake_copy``) to modify."""
    return make_fake_nuscenes(tmp_path_factory.mktemp("fake") / "ds")


@pytest.fixture(scope="session")
def fake_root_400(tmp_path_factory) -> Path:
    """Same scenes with 400x224 images (so resizing to 200x112 is exercised)."""
    return make_fake_nuscenes(tmp_path_factory.mktemp("fake400") / "ds", image_wh=(400, 224))


@pytest.fixture(scope="session")
def fake_root_1600(tmp_path_factory) -> Path:
    """1 scene x 3 samples with real nuScenes image records, 1600x900."""
    return make_fake_nuscenes(tmp_path_factory.mktemp("fake1600") / "ds", num_scenes=1,
                              num_samples=3, image_wh=(1600, 900))


@pytest.fixture
def fake_copy(fake_root, tmp_path) -> Path:
    """A private copy of ``fake_root`` that a test may break."""
    return Path(shutil.copytree(fake_root, tmp_path / "ds"))
