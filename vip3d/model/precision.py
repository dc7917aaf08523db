"""Lower-precision image convolutions: bfloat16 autocast over the backbone, FPN and image-head trunk.

About half of a cpu-small training step (53% in a profile) is convolution, forward and backward, on six camera images.
On CPUs with bfloat16 matrix units (Intel AMX, AVX512-BF16) oneDNN runs those in bfloat16 at about
twice the speed (measured here: backbone + FPN + image trunk of 3 frames forward and backward,
0.38-0.46 s in float32, 0.21 s in bfloat16). The weights, the optimiser and everything geometric
stay float32: only the convolutions' inputs are rounded, and their outputs are cast back to float32
before the head samples them, so projections, depths and box codes never see bfloat16 (a log depth
in bfloat16 would be rounded by up to 1.5%, a quarter of the depth error the model makes now).

Without such units bfloat16 convolutions are emulated and slower than float32, so ``AUTO`` picks
bfloat16 only on a CPU that reports them (and float32 on other devices).
"""
from __future__ import annotations

import contextlib
import functools

import torch

from vip3d.config import ImagePrecision


@functools.cache
def cpu_has_bf16_units() -> bool:
    """Whether this CPU has bfloat16 matrix instructions (AMX tiles or AVX512-BF16)."""
    try:
        return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())
    except AttributeError:  # an older torch without the probes: assume not
        return False


def resolve_precision(precision: ImagePrecision, device: torch.device) -> ImagePrecision:
    """FLOAT32 or BFLOAT16: what ``precision`` means on ``device`` of this machine."""
    if precision is ImagePrecision.AUTO:
        return ImagePrecision.BFLOAT16 if device.type == "cpu" and cpu_has_bf16_units() else ImagePrecision.FLOAT32
    return precision


def image_autocast(precision: ImagePrecision, device: torch.device) -> contextlib.AbstractContextManager:
    """The autocast context the image convolutions run in (a no-op for float32)."""
    if resolve_precision(precision, device) is ImagePrecision.BFLOAT16:
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def conv_layout(training: bool, device: torch.device) -> torch.memory_format:
    """The memory layout of the image convolutions' weights and inputs.

    Channels-last (NHWC, oneDNN's own) everywhere but training on a CPU: there the convolutions'
    backward runs faster in NCHW, in float32 (a cpu-small step ~10% on a 2-core AVX2 CPU) and in
    bfloat16 alike (backbone + FPN + image trunk forward and backward 0.88x on an AVX512-BF16 CPU),
    measured side by side (benchmarks/step_speedup.py), while their forward alone, streaming, is
    faster in NHWC (0.62x in bfloat16).
    """
    if training and device.type == "cpu":
        return torch.contiguous_format
    return torch.channels_last
