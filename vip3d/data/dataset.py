"""Training clips and streaming frames from a nuScenes-layout dataset, as typed batches.

    ds = ClipDataset(root, "train", DataConfig())          # every start index of every scene
    loader = make_loader(ds, batch_size=2, shuffle=True, num_workers=1)
    for clip in loader: clip: ClipBatch (frames of B clips, time order)
    for frame in scene_frames(root, "val", cfg): frame: FrameBatch, B = 1, scenes one after another

Each frame is expressed in its own keyframe's ego frame (see vip3d/data/batch.py).

Cost: decoding is most of it (JPEGs are decoded at reduced size with Pillow's draft mode), so
decoded frames are cached per process (DataConfig.frame_cache_mb). The cache lives as long as
the process: use make_loader (persistent workers), num_workers=0, or ``ds.preload()`` before
creating per-epoch loaders whose forked workers then inherit it.
"""
from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from vip3d.data.batch import ClipBatch, FrameBatch
from vip3d.data.config import MEAN_RGB, STD_RGB, DataConfig
from vip3d.data.cues import cue_classes, mirror_cues
from vip3d.data.geometry import apply, apply_xy, invert
from vip3d.data.images import (MIRROR_CAMERA, MIRROR_Y, ego_to_image, flip_camera, load_image, normalise,
                               scale_intrinsics, to_channels_first)
from vip3d.data.maps import cached_map_pieces, polylines_near
from vip3d.data.nuscenes_reader import NuScenesReader
from vip3d.data.splits import split_scene_names
from vip3d.errors import UserError


class FrameBuilder:
    """Turns one sample token into a FrameBatch with B = 1 (optionally mirrored left/right).

    The unmirrored arrays of a sample (uint8 images, calibration, ground truth, map) are kept in
    an LRU cache of ``cfg.frame_cache_mb`` per process: a keyframe is in ``clip_len`` clips, and
    from the second epoch on nothing is decoded again when the split fits.
    """

    def __init__(self, reader: NuScenesReader, cfg: DataConfig):
        self.reader, self.cfg = reader, cfg
        self._cache: OrderedDict[str, dict] = OrderedDict()
        self._cache_bytes = 0
        self._mirror = [cfg.cameras.index(MIRROR_CAMERA[c]) if MIRROR_CAMERA.get(c) in cfg.cameras else -1
                        for c in cfg.cameras]

    def map_pieces(self, location: str):
        """Cached polyline pieces of the map at ``location``."""
        return cached_map_pieces(self.reader.map_path(location), self.cfg.map_resolution_m,
                                 self.cfg.vectors_per_polyline)

    def arrays(self, sample_token: str) -> dict:
        """The unmirrored numpy arrays of a sample (cached; do not modify them)."""
        if sample_token in self._cache:
            self._cache.move_to_end(sample_token)
            return self._cache[sample_token]
        out = self._load(sample_token)
        size = sum(v.nbytes for v in out.values() if isinstance(v, np.ndarray))
        budget = self.cfg.frame_cache_mb * 2**20
        if size <= budget:
            self._cache[sample_token] = out
            self._cache_bytes += size
            while self._cache_bytes > budget:
                _, old = self._cache.popitem(last=False)
                self._cache_bytes -= sum(v.nbytes for v in old.values() if isinstance(v, np.ndarray))
        return out

    def _load(self, sample_token: str) -> dict:
        cfg, info = self.cfg, self.reader.sample(sample_token)
        images, Ks, Ts = [], [], []
        for channel in cfg.cameras:
            cam = info.cameras.get(channel)
            if cam is None:
                raise UserError(f"sample {sample_token} (scene {info.scene_name}) has no key-frame {channel} image")
            images.append(load_image(cam.path, cfg.image_hw, expect_wh=(cam.width, cam.height), crop_rows=cfg.crop_rows))
            Ks.append(scale_intrinsics(cam.intrinsics, (cam.width, cam.height), cfg.image_hw, cfg.crop_rows))
            Ts.append(cam.T_ego_cam)
        polylines, map_valid = polylines_near(self.map_pieces(info.location), info.T_global_ego,
                                              cfg.map_radius_m, cfg.max_polylines)
        return dict(images=to_channels_first(np.stack(images)), K=np.stack(Ks), T=np.stack(Ts), T_global_ego=info.T_global_ego,
                    timestamp_s=info.timestamp_us * 1e-6, scene_name=info.scene_name,
                    polylines=polylines, map_valid=map_valid,
                    **self._ground_truth(sample_token, info.T_global_ego))

    def build(self, sample_token: str, flip: bool = False) -> FrameBatch:
        """The FrameBatch (B = 1) of keyframe ``sample_token``; ``flip`` mirrors it left/right."""
        a = self.arrays(sample_token)
        images, K, T, T_global_ego = a["images"], a["K"], a["T"], a["T_global_ego"]
        boxes, future, past, polylines, cues = a["boxes"], a["future"], a["past"], a["polylines"], a["cues"]
        if flip:
            if min(self._mirror) < 0:
                raise UserError(f"flip augmentation needs mirrored camera pairs; cameras are {self.cfg.cameras}")
            m = self._mirror  # slot i shows the mirror image of camera m[i]
            images = images[m, :, :, ::-1]
            K, T = zip(*(flip_camera(K[j], T[j], self.cfg.image_hw[1]) for j in m))
            K, T = np.stack(K), np.stack(T)
            T_global_ego = MIRROR_Y @ T_global_ego @ MIRROR_Y
            boxes, future, past, polylines = boxes.copy(), future.copy(), past.copy(), polylines.copy()
            for arr in (boxes, future, past):
                arr[..., 1] *= -1
            boxes[:, [6, 8]] *= -1
            polylines[..., [1, 3]] *= -1
            cues = mirror_cues(cues)
        f32 = lambda x: torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None]  # noqa: E731
        ok = lambda x: torch.from_numpy(np.ascontiguousarray(x, dtype=bool))[None]  # noqa: E731
        return FrameBatch(
            images=normalise(images, MEAN_RGB, STD_RGB)[None],
            intrinsics=f32(K), T_ego_cam=f32(T),
            ego_to_image=f32(np.stack([ego_to_image(k, t) for k, t in zip(K, T)])),
            T_global_ego=f32(T_global_ego),
            timestamp_s=torch.tensor([a["timestamp_s"]], dtype=torch.float64),
            gt_boxes=f32(boxes), gt_labels=torch.from_numpy(a["labels"].copy())[None],
            gt_instance=torch.from_numpy(a["instance"].copy())[None], gt_valid=ok(a["valid"]),
            gt_future=f32(future), gt_future_valid=ok(a["future_valid"]),
            gt_past=f32(past), gt_past_valid=ok(a["past_valid"]),
            gt_cues=torch.from_numpy(np.ascontiguousarray(cues))[None], gt_cues_valid=ok(a["cues_valid"]),
            map_polylines=f32(polylines), map_valid=ok(a["map_valid"]),
            sample_token=[sample_token], scene_name=[a["scene_name"]])

    def _ground_truth(self, sample_token: str, T_global_ego: np.ndarray) -> dict[str, np.ndarray]:
        """Padded ego-frame ground truth of one sample: the M nearest agents within gt_range_m."""
        cfg = self.cfg
        m, t, tp = cfg.max_agents, cfg.future_steps, cfg.past_steps
        T_ego_global = invert(T_global_ego)
        r = T_ego_global[:3, :3]
        rows = []
        for ann in self.reader.annotations(sample_token):
            centre = apply(T_ego_global, ann.translation)
            if max(abs(centre[0]), abs(centre[1])) > cfg.gt_range_m:
                continue
            heading = r @ np.array([np.cos(ann.yaw), np.sin(ann.yaw), 0.0])
            vel = r @ np.array([*np.nan_to_num(ann.velocity[:2]), 0.0])  # unknown (NaN): a target of 0
            rows.append((np.hypot(centre[0], centre[1]), ann, centre, np.arctan2(heading[1], heading[0]), vel))
        rows.sort(key=lambda row: row[0])
        out = {"boxes": np.zeros((m, 9)), "labels": np.zeros(m, dtype=np.int64),
               "instance": np.zeros(m, dtype=np.int64), "valid": np.zeros(m, dtype=bool),
               "future": np.zeros((m, t, 2)), "future_valid": np.zeros((m, t), dtype=bool),
               "past": np.zeros((m, tp, 2)), "past_valid": np.zeros((m, tp), dtype=bool),
               "cues": np.zeros((m, 3), dtype=np.int64), "cues_valid": np.zeros((m, 3), dtype=bool)}
        for i, (_, ann, centre, yaw, vel) in enumerate(rows[:m]):
            out["boxes"][i] = [*centre, *ann.size_wlh, yaw, vel[0], vel[1]]
            out["labels"][i], out["instance"][i], out["valid"][i] = ann.label, ann.instance_index, True
            out["cues"][i], out["cues_valid"][i] = cue_classes(self.reader.cues.get(ann.token), ann.label, ann.yaw)
            z = float(ann.translation[2])
            fut, fut_ok = self.reader.trajectory(ann.token, t, forward=True)
            out["future"][i] = apply_xy(T_ego_global, fut, z) * fut_ok[:, None]
            out["future_valid"][i] = fut_ok
            if tp:
                past, past_ok = self.reader.trajectory(ann.token, tp, forward=False)
                out["past"][i] = (apply_xy(T_ego_global, past, z) * past_ok[:, None])[::-1]  # oldest first
                out["past_valid"][i] = past_ok[::-1]
        return out


class ClipDataset(Dataset):
    """Clips of ``cfg.clip_len`` consecutive keyframes: every start index of every scene of a split.

    Item i is a ClipBatch with B = 1; ``collate_clips`` concatenates items. With ``cfg.augment``,
    a clip is mirrored left/right with probability 1/2, decided by (seed, epoch, index) so that
    runs and resumed runs see the same data. The epoch comes with the index from
    ``EpochSampler`` (``ds[(i, epoch)]``), which also works with persistent workers; a plain
    ``ds[i]`` uses epoch 0.
    """

    def __init__(self, root: Path | str | NuScenesReader, split: str, cfg: DataConfig, seed: int = 0):
        self.reader = root if isinstance(root, NuScenesReader) else NuScenesReader(root)
        self.cfg, self.split, self.seed = cfg, split, seed
        self.builder = FrameBuilder(self.reader, cfg)
        self.scene_names = split_scene_names(self.reader, split)
        if not self.scene_names:
            raise UserError(f"split {split!r} of {self.reader.root} has no scenes")
        self.clips: list[tuple[str, ...]] = []
        for name in self.scene_names:
            tokens = self.reader.scene(name).sample_tokens
            self.clips += [tokens[i:i + cfg.clip_len] for i in range(len(tokens) - cfg.clip_len + 1)]
            self.builder.map_pieces(self.reader.scene(name).location)  # cache before workers fork
        if not self.clips:
            raise UserError(f"split {split!r} of {self.reader.root} has no scene with "
                            f"{cfg.clip_len} or more keyframes")

    def __len__(self) -> int:
        return len(self.clips)

    def preload(self) -> int:
        """Decode every keyframe of the split into this process's frame cache; returns how many fit.

        Worth it before DataLoaders whose workers are not persistent: forked workers inherit the
        filled cache (copy-on-write) instead of decoding again every epoch.
        """
        tokens = list(dict.fromkeys(tok for clip in self.clips for tok in clip))
        for tok in tokens:
            self.builder.arrays(tok)
        return len(self.builder._cache)

    def flipped(self, index: int, epoch: int = 0) -> bool:
        """Whether clip ``index`` is mirrored in ``epoch``."""
        if not self.cfg.augment:
            return False
        return bool(np.random.default_rng([self.seed, epoch, index]).random() < 0.5)

    def __getitem__(self, item: int | tuple[int, int]) -> ClipBatch:
        index, epoch = item if isinstance(item, tuple) else (item, 0)
        flip = self.flipped(index, epoch)
        return ClipBatch([self.builder.build(tok, flip) for tok in self.clips[index]])


class EpochSampler(Sampler):
    """Yields (index, epoch): a seeded permutation per epoch (or 0..n-1 without shuffle).

    Each pass over the loader uses ``epoch`` and then advances it. To resume exactly, call
    ``set_epoch(e, skip_items=k)`` before the next pass: it replays epoch e from item k on
    (k = batches done x batch size) without loading the skipped clips. The same (seed, epoch)
    always gives the same order.
    """

    def __init__(self, num_items: int, shuffle: bool = True, seed: int = 0):
        self.num_items, self.shuffle, self.seed = num_items, shuffle, seed
        self.epoch, self.skip_items = 0, 0

    def set_epoch(self, epoch: int, skip_items: int = 0) -> None:
        """The epoch the next pass uses, and how many of its first items to leave out."""
        if not 0 <= skip_items <= self.num_items:
            raise ValueError(f"skip_items must be in [0, {self.num_items}], got {skip_items}")
        self.epoch, self.skip_items = epoch, skip_items

    def __len__(self) -> int:
        return self.num_items - self.skip_items

    def __iter__(self):
        epoch, skip = self.epoch, self.skip_items
        self.epoch, self.skip_items = epoch + 1, 0
        order = (np.random.default_rng([self.seed, epoch]).permutation(self.num_items) if self.shuffle
                 else np.arange(self.num_items))
        return iter([(int(i), epoch) for i in order[skip:]])


def collate_clips(items: list[ClipBatch]) -> ClipBatch:
    """DataLoader collate: B items with B = 1 each -> one ClipBatch of B clips."""
    return ClipBatch.cat(items)


def make_loader(dataset: ClipDataset, batch_size: int, shuffle: bool = True, num_workers: int = 1,
                seed: int = 0, drop_last: bool = False) -> DataLoader:
    """A DataLoader of ClipBatch over an ``EpochSampler`` (``loader.sampler.set_epoch`` to resume).

    Workers are persistent so that their frame caches live across epochs.
    """
    return DataLoader(dataset, batch_size=batch_size, sampler=EpochSampler(len(dataset), shuffle, seed),
                      num_workers=num_workers, collate_fn=collate_clips, drop_last=drop_last,
                      persistent_workers=num_workers > 0, prefetch_factor=2 if num_workers > 0 else None)


def scene_frames(root: Path | str | NuScenesReader, split: str, cfg: DataConfig,
                 scenes: list[str] | None = None, new_scene: Callable[[], object] | None = None) -> Iterator[FrameBatch]:
    """FrameBatch with B = 1 for every keyframe of the split, scene by scene, in time order.

    A new scene starts where ``frame.scene_name[0]`` changes; ``new_scene`` (a tracker's reset) is
    called there, before its first frame is yielded. ``scenes`` restricts to those scene names (in
    the given order).
    """
    reader = root if isinstance(root, NuScenesReader) else NuScenesReader(root)
    builder = FrameBuilder(reader, replace(cfg, frame_cache_mb=0))  # each frame is read once
    for name in scenes if scenes is not None else split_scene_names(reader, split):
        if new_scene is not None:
            new_scene()
        for tok in reader.scene(name).sample_tokens:
            yield builder.build(tok)
