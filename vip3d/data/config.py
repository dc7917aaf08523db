"""DataConfig: everything the data side needs to turn a nuScenes-layout dataset into batches."""
from __future__ import annotations

from dataclasses import dataclass

#: Camera order of every batch (nuScenes names; the same order as renderers/rig.py, not imported).
CAMERA_NAMES: tuple[str, ...] = (
    "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT",
)
#: vip3d class names in label order; a category maps to the class it starts with
#: ("vehicle" <- vehicle.*, "pedestrian" <- human.pedestrian.*)
CLASSES: tuple[str, ...] = ("vehicle", "pedestrian")
#: per-channel normalisation of images scaled to [0, 1] (ImageNet's statistics)
MEAN_RGB, STD_RGB = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class DataConfig:
    """How clips are built (why cpu-small crops and resizes as it does: results/settings.md#image-size)."""

    image_hw: tuple[int, int] = (112, 200)  # (H, W) the images are resized to [px], intrinsics scaled with them
    crop_rows: tuple[float, float] = (0.0, 1.0)  # (top, bottom) band of each image kept before the resize [fraction]
    clip_len: int = 3  # keyframes per training clip (the paper's 3); see results/settings.md#clip-len
    future_steps: int = 12  # future positions per agent at 2 Hz (12 = 6 s)
    past_steps: int = 4  # past positions per agent at 2 Hz (4 = 2 s)
    map_radius_m: float = 50.0  # map polylines with a point within this distance of the ego are kept [m]
    max_polylines: int = 64  # P, map polylines per frame after padding (nearest first when cut)
    vectors_per_polyline: int = 10  # S, vectors per polyline; lanes are cut into pieces of S vectors
    map_resolution_m: float = 1.0  # spacing of the points sampled along lanes and crosswalk edges [m]
    max_agents: int = 64  # M, ground-truth agents per frame after padding (nearest first when cut)
    gt_range_m: float = 51.2  # agents with |x| or |y| beyond this in the ego frame are not ground truth [m]
    augment: bool = False  # random horizontal flip of whole training clips (left/right cameras swapped, y -> -y)
    cameras: tuple[str, ...] = CAMERA_NAMES  # camera channels, in batch order
    frame_cache_mb: int = 512  # per-process LRU cache of decoded, resized frames [MiB] (0: off; ~0.45 MiB a keyframe at 200x112)

    def __post_init__(self) -> None:
        # A config file gives lists where the fields are tuples: store tuples (hashable, comparable).
        for name in ("image_hw", "crop_rows", "cameras"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        h, w = self.image_hw
        if h <= 0 or w <= 0:
            raise ValueError(f"DataConfig.image_hw must be positive, got {self.image_hw}")
        if len(self.crop_rows) != 2 or not 0.0 <= self.crop_rows[0] < self.crop_rows[1] <= 1.0:
            raise ValueError(f"DataConfig.crop_rows must be (top, bottom) with 0 <= top < bottom <= 1, got {self.crop_rows}")
        if self.clip_len < 1 or self.future_steps < 1 or self.past_steps < 0:
            raise ValueError("DataConfig: clip_len and future_steps must be >= 1, past_steps >= 0")
        if self.max_polylines < 1 or self.vectors_per_polyline < 1 or self.max_agents < 1:
            raise ValueError("DataConfig: max_polylines, vectors_per_polyline, max_agents must be >= 1")
        if self.map_resolution_m <= 0 or self.map_radius_m <= 0:
            raise ValueError("DataConfig: map_resolution_m and map_radius_m must be > 0")
        if self.frame_cache_mb < 0:
            raise ValueError("DataConfig.frame_cache_mb must be >= 0")
        if len(set(self.cameras)) != len(self.cameras) or not self.cameras:
            raise ValueError(f"DataConfig.cameras must be distinct channel names, got {self.cameras}")

    @property
    def map_points_per_polyline(self) -> int:
        """Points sampled per polyline piece (S vectors need S + 1 points)."""
        return self.vectors_per_polyline + 1


#: Presets matching the model presets' resolutions.
CPU_TINY_DATA = DataConfig(image_hw=(112, 200), max_polylines=32, max_agents=32)
CPU_SMALL_DATA = DataConfig(image_hw=(112, 200))
PAPER_DATA = DataConfig(image_hw=(900, 1600), max_polylines=128, max_agents=128)
