"""What the writer is configured by (everything that changes bytes on disk but not the world)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class WriterConfig:
    """How a simulated scene becomes files.

    Attributes:
        jpeg_quality: Pillow JPEG quality of the camera images (fixed so that images are reproducible).
        lidar_stride_px: keep every n-th depth pixel along both image axes for the LIDAR_TOP cloud
            (400x225 cameras, stride 6: about 12k points, 240 kB per keyframe; nuScenes has 34k).
        lidar_max_range_m: drop depth points farther than this from the lidar [m].
        lidar_num_rings: number of elevation rings the 5th point column is binned into.
        lidar_box_margin_m: a point counts for an annotation's num_lidar_pts if it hit an object and
            lies inside the box grown by this margin [m] (depth points sit on the surface, exactly on
            the box boundary, where float rounding would otherwise drop about half of them).
        annotate_range_m: annotate agents whose centre is within this xy distance of the ego [m].
        annotate_occluded: also annotate agents in range that no camera sees and no lidar point hits
            (nuScenes annotates only objects with at least one lidar or radar point).
        float_decimals: decimals kept for floats in the JSON tables (stable, compact text).
        train_fraction: share of scenes in the train split (the rest is val).
    """

    jpeg_quality: int = 90
    lidar_stride_px: int = 6
    lidar_max_range_m: float = 80.0
    lidar_num_rings: int = 32
    lidar_box_margin_m: float = 0.1
    annotate_range_m: float = 60.0
    annotate_occluded: bool = False
    float_decimals: int = 6
    train_fraction: float = 0.8

    def __post_init__(self):
        if not 1 <= self.jpeg_quality <= 95:
            raise ValueError(f"jpeg_quality must be in 1..95, got {self.jpeg_quality}")
        if self.lidar_stride_px < 1:
            raise ValueError(f"lidar_stride_px must be >= 1, got {self.lidar_stride_px}")
        if not 0.0 <= self.train_fraction <= 1.0:
            raise ValueError(f"train_fraction must be in [0, 1], got {self.train_fraction}")
        if self.annotate_range_m <= 0 or self.lidar_max_range_m <= 0:
            raise ValueError("annotate_range_m and lidar_max_range_m must be positive")
