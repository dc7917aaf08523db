"""Typed, batch-first batches that the data side hands to the model (docs/CONTRACTS.md "Batches").

Shape letters used below:
    B  clips in the batch                N  cameras (6, in CAMERA_NAMES order)
    H, W  resized image height / width   M  max agents per frame (padded, see ``gt_valid``)
    T  future steps (12, 0.5 s apart)    Tp past steps (4, 0.5 s apart, oldest first)
    P  max map polylines (padded)        S  points per polyline    F  features per map vector

All geometry is in the *current* frame's ego frame (x forward, y left, z up, metres) unless the
field name says otherwise. Padded rows carry zeros and a False valid flag; never read them.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

#: vip3d class indices (``gt_labels``); nuScenes category prefixes map onto them.
CLASS_NAMES: tuple[str, ...] = ("vehicle", "pedestrian")
VEHICLE, PEDESTRIAN = 0, 1


@dataclass
class FrameBatch:
    """One keyframe of B clips; "ego" is that keyframe's ego vehicle.

    Attributes:
        images: (B, N, 3, H, W) float32, normalised with the DataConfig mean/std.
        intrinsics: (B, N, 3, 3) float32, K of the *resized* images [pixels].
        T_ego_cam: (B, N, 4, 4) float32, camera (OpenCV axes) -> ego.
        ego_to_image: (B, N, 3, 4) float32, K @ inv(T_ego_cam)[:3]; maps homogeneous ego points to
            homogeneous pixels of the resized image (divide by the third row, keep z > 0).
        T_global_ego: (B, 4, 4) float32, ego -> global; float32 loses ~mm at km-scale coordinates,
            which is why everything the model sees is in the ego frame.
        timestamp_s: (B,) float64, keyframe time [s] (nuScenes microseconds / 1e6).
        gt_boxes: (B, M, 9) float32, [x, y, z, w, l, h, yaw, vx, vy]; centre [m], size
            (width, length, height) [m], yaw about +z [rad] with 0 along ego +x, velocity [m/s].
        gt_labels: (B, M) int64, 0 vehicle, 1 pedestrian (CLASS_NAMES).
        gt_instance: (B, M) int64, index into the dataset's instance table, stable across frames.
        gt_valid: (B, M) bool.
        gt_future: (B, M, T, 2) float32, future centre xy at +0.5 s .. +6 s [m, this ego frame].
        gt_future_valid: (B, M, T) bool, False after the agent's annotation chain ends.
        gt_past: (B, M, Tp, 2) float32, past centre xy at -2 s .. -0.5 s, oldest first.
        gt_past_valid: (B, M, Tp) bool.
        gt_cues: (B, M, 3) int64, the class of each cue attribute now (indicator, brake, head;
            vip3d/data/cues.py), from a SimScenes dataset's cue tables.
        gt_cues_valid: (B, M, 3) bool, whether the attribute applies and is known (none on nuScenes).
        map_polylines: (B, P, S, F) float32, VectorNet vectors (see vip3d/data/maps.py for F).
        map_valid: (B, P, S) bool, per vector.
        sample_token: list[str] of length B.
        scene_name: list[str] of length B.
    """

    images: torch.Tensor
    intrinsics: torch.Tensor
    T_ego_cam: torch.Tensor
    ego_to_image: torch.Tensor
    T_global_ego: torch.Tensor
    timestamp_s: torch.Tensor
    gt_boxes: torch.Tensor
    gt_labels: torch.Tensor
    gt_instance: torch.Tensor
    gt_valid: torch.Tensor
    gt_future: torch.Tensor
    gt_future_valid: torch.Tensor
    gt_past: torch.Tensor
    gt_past_valid: torch.Tensor
    gt_cues: torch.Tensor
    gt_cues_valid: torch.Tensor
    map_polylines: torch.Tensor
    map_valid: torch.Tensor
    sample_token: list[str]
    scene_name: list[str]

    @property
    def batch_size(self) -> int:
        """B."""
        return int(self.images.shape[0])

    def to(self, device: torch.device | str, non_blocking: bool = False) -> FrameBatch:
        """A copy with every tensor on ``device`` (dtypes unchanged); string lists are shared."""
        moved = {
            f.name: getattr(self, f.name).to(device, non_blocking=non_blocking)
            for f in fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return replace(self, **moved)

    def pin_memory(self) -> FrameBatch:
        """A copy with every tensor in pinned memory (DataLoader(pin_memory=True) calls this)."""
        pinned = {
            f.name: getattr(self, f.name).pin_memory()
            for f in fields(self)
            if isinstance(getattr(self, f.name), torch.Tensor)
        }
        return replace(self, **pinned)

    @staticmethod
    def cat(frames: list[FrameBatch]) -> FrameBatch:
        """Concatenate frame batches along B (all must share N, H, W, M, P, S, F)."""
        if not frames:
            raise ValueError("FrameBatch.cat needs at least one FrameBatch")
        out = {}
        for f in fields(FrameBatch):
            values = [getattr(fr, f.name) for fr in frames]
            if isinstance(values[0], torch.Tensor):
                out[f.name] = torch.cat(values, dim=0)
            else:
                out[f.name] = [s for v in values for s in v]
        return FrameBatch(**out)


@dataclass
class ClipBatch:
    """B clips of consecutive keyframes, ``frames`` in time order (3 by default).

    Each FrameBatch is expressed in its own keyframe's ego frame; the ego motion between frames
    is ``inv(frames[t].T_global_ego) @ frames[t-1].T_global_ego`` (previous ego -> current ego).
    ``gt_instance`` is comparable across the frames of a clip.
    """

    frames: list[FrameBatch]

    @property
    def batch_size(self) -> int:
        """B."""
        return self.frames[0].batch_size

    @property
    def num_frames(self) -> int:
        """Clip length (frames per clip)."""
        return len(self.frames)

    def to(self, device: torch.device | str, non_blocking: bool = False) -> ClipBatch:
        """A copy with every frame on ``device``."""
        return ClipBatch([f.to(device, non_blocking=non_blocking) for f in self.frames])

    def pin_memory(self) -> ClipBatch:
        """A copy with every frame in pinned memory."""
        return ClipBatch([f.pin_memory() for f in self.frames])

    @staticmethod
    def cat(clips: list[ClipBatch]) -> ClipBatch:
        """Concatenate clips of equal length along B."""
        if not clips:
            raise ValueError("ClipBatch.cat needs at least one ClipBatch")
        lengths = {c.num_frames for c in clips}
        if len(lengths) != 1:
            raise ValueError(f"ClipBatch.cat: clips of different lengths {sorted(lengths)}")
        return ClipBatch([FrameBatch.cat([c.frames[t] for c in clips]) for t in range(clips[0].num_frames)])
