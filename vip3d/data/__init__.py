"""vip3d data side: nuScenes-layout reader, HD-map polylines, typed batches, clips and frames."""
from vip3d.data.batch import CLASS_NAMES, ClipBatch, FrameBatch
from vip3d.data.config import CAMERA_NAMES, CPU_SMALL_DATA, CPU_TINY_DATA, PAPER_DATA, DataConfig
from vip3d.data.dataset import (ClipDataset, EpochSampler, FrameBuilder, collate_clips, make_loader,
                                scene_frames)
from vip3d.data.ground_truth import GroundTruth, GTAgent
from vip3d.data.maps import MAP_FEATURES
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import resolve_splits, split_scene_names

__all__ = [
    "CAMERA_NAMES", "CLASS_NAMES", "CPU_SMALL_DATA", "CPU_TINY_DATA", "PAPER_DATA", "ClipBatch",
    "ClipDataset", "DataConfig", "EpochSampler", "FrameBatch", "FrameBuilder", "GTAgent", "GroundTruth",
    "MAP_FEATURES", "NuScenesReader", "collate_clips", "make_loader", "resolve_splits",
    "scene_frames", "split_scene_names",
]
