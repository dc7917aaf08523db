"""DataConfig: cross-field checks and tuples from config-file lists."""
import pytest

from vip3d.data.config import CAMERA_NAMES, DataConfig


def test_lists_become_tuples_and_bad_values_are_refused():
    cfg = DataConfig(image_hw=[56, 100], cameras=list(CAMERA_NAMES), crop_rows=[0.2, 0.9])
    assert cfg.image_hw == (56, 100) and cfg.cameras == CAMERA_NAMES and cfg.crop_rows == (0.2, 0.9)
    assert cfg.map_points_per_polyline == cfg.vectors_per_polyline + 1
    with pytest.raises(ValueError, match="image_hw"):
        DataConfig(image_hw=(0, 10))
    with pytest.raises(ValueError, match="cameras"):
        DataConfig(cameras=("CAM_FRONT", "CAM_FRONT"))
    with pytest.raises(ValueError, match="frame_cache_mb"):
        DataConfig(frame_cache_mb=-1)
