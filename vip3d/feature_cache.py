"""Frozen image features: a pretrained backbone + FPN run once per image set, their levels kept on disk.

A later stage (tracking, prediction) that starts from a perception checkpoint can leave its
backbone and FPN as they are: their features then depend only on the images and those weights, so
they are computed the first time a frame's six images are seen and read back after (``vip3d train
--init W --feature-cache DIR``), or computed every step without files (``--freeze-backbone``: no
backward through them, no disk). What is still trained (image head, DETR3D head, tracker, map,
decoder) reads the same features either way.

Layout: ``DIR/<w>-<precision>/<ab>/<key>.pt`` where ``w`` is the first 16 hex digits of the sha256
of the frozen weights (backbone + FPN tensors, in state-dict order: other weights, another folder, so
a changed checkpoint never reads stale features), ``precision`` the convolutions' (float32, or
bfloat16 on a CPU with the units: other features) and ``key`` the blake2b digest of one sample's image tensor
(its shape and bytes: a flipped or cropped frame is another key). A file holds that sample's FPN
levels in float16 (half the disk of float32; the features after the FPN's GroupNorm are O(1), well
inside float16's range and its 3 significant digits), written to a temporary name and renamed into
place, so a crash leaves no half file. Every read goes through float16, hit or miss, so a run reads
the same numbers whether the cache was warm or cold. A file that does not load (truncated,
overwritten) is computed again and replaced, with one warning line.
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import torch

from vip3d.errors import UserError, naming
from vip3d.files import atomic_path, write_json_atomic
from vip3d.model.precision import resolve_precision
from vip3d.safe_load import safe_torch_load

FORMAT = "vip3d-feature-cache/1"
MANIFEST = "cache.json"


def frozen_weights_sha256(model: torch.nn.Module) -> str:
    """sha256 of the backbone's and FPN's tensors (names, shapes, dtypes and bytes, in state-dict order)."""
    digest = hashlib.sha256()
    for part in (model.backbone, model.fpn):
        for name, tensor in part.state_dict().items():
            t = tensor.detach().cpu().clone(memory_format=torch.contiguous_format)  # logical order, any layout
            digest.update(f"{name}:{tuple(t.shape)}:{t.dtype};".encode())
            digest.update(t.flatten().view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return digest.hexdigest()


def images_key(images: torch.Tensor) -> str:
    """The blake2b digest of one sample's (N, 3, H, W) images: their shape and float bytes."""
    t = images.detach().cpu().clone(memory_format=torch.contiguous_format)
    digest = hashlib.blake2b(f"{tuple(t.shape)}:{t.dtype};".encode(), digest_size=20)
    digest.update(t.numpy().tobytes())
    return digest.hexdigest()


def _write_atomic(path: Path, levels: list[torch.Tensor]) -> None:
    with atomic_path(path) as tmp:  # a cache file is whole or absent (a damaged one is rebuilt anyway)
        torch.save(levels, tmp)


class FrozenFeatures:
    """FPN levels of ``model``'s frozen backbone + FPN, computed for every call (eval mode, no gradient).

    The levels go through float16 as the cache's files do, so a run reads the same numbers with the
    cache (``FeatureCache``) or without it (``vip3d train --freeze-backbone``)."""

    def __init__(self, model: torch.nn.Module):
        self.model = model

    @torch.no_grad()
    def _compute(self, images: torch.Tensor) -> list[torch.Tensor]:
        """(N, 3, H, W) -> FPN levels (N, C, h, w) float16, backbone and FPN in eval mode."""
        parts = (self.model.backbone, self.model.fpn)
        modes = [p.training for p in parts]
        for p in parts:
            p.eval()
        try:
            levels = self.model.image_features(images.unsqueeze(0))
        finally:
            for p, mode in zip(parts, modes):
                p.train(mode)
        return [f[0].to(torch.float16).contiguous() for f in levels]

    def _levels(self, sample: torch.Tensor) -> list[torch.Tensor]:
        """One sample's (N, 3, H, W) images -> its float16 levels."""
        return self._compute(sample)

    def __call__(self, images: torch.Tensor) -> list[torch.Tensor]:
        """(B, N, 3, H, W) images -> FPN levels, each (B, N, C, h, w) float32 (through float16)."""
        per_sample = [self._levels(sample) for sample in images]
        return [torch.stack([s[i] for s in per_sample]).to(images.device, torch.float32)
                for i in range(len(per_sample[0]))]


class FeatureCache(FrozenFeatures):
    """FPN levels of ``model``'s frozen backbone + FPN for any images, from ``root`` or computed once."""

    def __init__(self, root: str | Path, model: torch.nn.Module):
        super().__init__(model)
        self.weights_sha256 = frozen_weights_sha256(model)
        # bfloat16 convolutions (a host with the units) give other features than float32 ones
        self.precision = resolve_precision(model.cfg.image_precision, model.det_query.device).value
        self.dir = Path(root) / f"{self.weights_sha256[:16]}-{self.precision}"
        self.hits = self.misses = self.rebuilt = 0
        manifest = self.dir / MANIFEST
        with naming(self.dir):
            self.dir.mkdir(parents=True, exist_ok=True)
            if not manifest.is_file():
                write_json_atomic(manifest, {"format": FORMAT, "weights_sha256": self.weights_sha256,
                                             "dtype": "float16", "image_precision": self.precision})

    def path(self, key: str) -> Path:
        """Where the features of images with digest ``key`` live."""
        return self.dir / key[:2] / f"{key}.pt"

    def _load(self, path: Path) -> list[torch.Tensor] | None:
        if not path.is_file():
            return None
        try:
            levels = safe_torch_load(path)
            if not (isinstance(levels, list) and levels and all(isinstance(t, torch.Tensor) for t in levels)):
                raise ValueError("not a list of tensors")
            return levels
        except Exception as err:  # noqa: BLE001 - any unreadable file is rebuilt, never trusted
            print(f"vip3d: feature cache {path}: unreadable ({type(err).__name__}); computing it again",
                  file=sys.stderr)
            self.rebuilt += 1
            return None

    def _levels(self, sample: torch.Tensor) -> list[torch.Tensor]:
        """From the file of ``sample``'s digest, or computed and written there."""
        path = self.path(images_key(sample))
        levels = self._load(path)
        if levels is None:
            self.misses += 1
            levels = self._compute(sample)
            with naming(path):
                _write_atomic(path, levels)
        else:
            self.hits += 1
        return levels

    def size_bytes(self) -> int:
        """Bytes the feature files of these weights take on disk."""
        return sum(p.stat().st_size for p in self.dir.glob("*/*.pt"))


def check_frozen(root: str | Path | None, pretrained: bool) -> None:
    """Raise UserError unless the backbone to freeze is ``pretrained`` and ``root`` (None: no cache)
    can be a cache folder."""
    flag = "--freeze-backbone" if root is None else "--feature-cache"
    if not pretrained:
        raise UserError(f"{flag} freezes a pretrained backbone and FPN: give --init WEIGHTS too")
    if root is not None and Path(root).exists() and not Path(root).is_dir():
        raise UserError(f"{root}: --feature-cache must be a folder, and this is a file")


def freeze_backbone(model: torch.nn.Module, cache_root: str | Path | None = None) -> FrozenFeatures:
    """Freeze ``model``'s backbone and FPN (no gradient, not trained) and read their features through
    a ``FeatureCache`` at ``cache_root`` from now on, or computed every step (``FrozenFeatures``) when
    it is None; returns the feature source."""
    if cache_root is not None:
        check_frozen(cache_root, pretrained=True)
    for part in (model.backbone, model.fpn):
        part.requires_grad_(False)
    source = FrozenFeatures(model) if cache_root is None else FeatureCache(cache_root, model)
    model.use_feature_source(source)
    return source
