"""Camera images: cheap reduced-size JPEG decoding, resizing, intrinsics that match, flipping.

Pixel convention: continuous coordinates with pixel i covering [i, i + 1) (OpenGL/pyrender's).
In it, resizing by (sx, sy) maps u -> sx * u exactly, so K scales by diag(sx, sy, 1), and a
horizontal flip maps u -> W - u, so cx -> W - cx. (Devkit-style code that scales K the same way
agrees; a pixel-centre convention would differ by half a pixel.)
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image, UnidentifiedImageError

from vip3d.errors import UserError


def load_image(path: Path, out_hw: tuple[int, int], expect_wh: tuple[int, int] | None = None,
               crop_rows: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """RGB image (H, W, 3) uint8: the band ``crop_rows`` of it resized to ``out_hw``.

    ``crop_rows`` is (top, bottom) as fractions of the image height (continuous coordinates, so the
    band need not start on a pixel edge); JPEGs are decoded at reduced size where that still leaves
    the band at least ``out_hw``. ``expect_wh`` is the size its sample_data record claims (the
    intrinsics belong to it).
    """
    h, w = out_hw
    top, bottom = crop_rows
    try:
        with Image.open(path) as img:
            if expect_wh is not None and img.size != tuple(expect_wh):
                raise UserError(f"image {path} is {img.size[0]}x{img.size[1]} but its sample_data "
                                f"record says {expect_wh[0]}x{expect_wh[1]}")
            # draft() lets libjpeg decode at 1/2, 1/4 or 1/8 scale, never below the asked size.
            img.draft("RGB", (w, int(np.ceil(h / (bottom - top)))))
            img = img.convert("RGB")
            if (top, bottom) != (0.0, 1.0):
                img = img.resize((w, h), Image.BILINEAR, box=(0.0, top * img.height, img.width, bottom * img.height))
            elif img.size != (w, h):
                img = img.resize((w, h), Image.BILINEAR)
            return np.asarray(img, dtype=np.uint8)
    except FileNotFoundError:
        raise UserError(f"camera image {path} is missing") from None
    except (UnidentifiedImageError, OSError) as err:
        raise UserError(f"camera image {path} cannot be decoded: {err}") from None


def scale_intrinsics(K: np.ndarray, src_wh: tuple[int, int], out_hw: tuple[int, int],
                     crop_rows: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """K (3, 3) of an image of size ``src_wh`` after cutting the band ``crop_rows`` (fractions of
    its height, as ``load_image``) out of it and resizing that to ``out_hw``: v -> (v - top) * sy."""
    top, bottom = crop_rows[0] * src_wh[1], crop_rows[1] * src_wh[1]
    sx, sy = out_hw[1] / src_wh[0], out_hw[0] / (bottom - top)
    shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -top], [0.0, 0.0, 1.0]])
    return np.diag([sx, sy, 1.0]) @ shift @ K


def ego_to_image(K: np.ndarray, T_ego_cam: np.ndarray) -> np.ndarray:
    """(3, 4) projection of homogeneous ego points to homogeneous pixels: K @ inv(T_ego_cam)[:3]."""
    r, t = T_ego_cam[:3, :3], T_ego_cam[:3, 3]
    return K @ np.concatenate([r.T, (-r.T @ t)[:, None]], axis=1)


def to_channels_first(images: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) -> contiguous (..., 3, H, W), same dtype."""
    return np.ascontiguousarray(np.moveaxis(images, -1, -3))


def normalise(images: np.ndarray, mean_rgb, std_rgb) -> torch.Tensor:
    """(N, 3, H, W) uint8 -> (N, 3, H, W) float32 tensor, (x / 255 - mean) / std."""
    x = torch.from_numpy(np.ascontiguousarray(images)).float()
    mean = torch.tensor(mean_rgb, dtype=torch.float32).view(1, 3, 1, 1) * 255.0
    inv_std = 1.0 / (torch.tensor(std_rgb, dtype=torch.float32).view(1, 3, 1, 1) * 255.0)
    return x.sub_(mean).mul_(inv_std)


#: A mirrored rig: the camera in each slot after a left/right flip.
MIRROR_CAMERA = {
    "CAM_FRONT": "CAM_FRONT", "CAM_BACK": "CAM_BACK",
    "CAM_FRONT_LEFT": "CAM_FRONT_RIGHT", "CAM_FRONT_RIGHT": "CAM_FRONT_LEFT",
    "CAM_BACK_LEFT": "CAM_BACK_RIGHT", "CAM_BACK_RIGHT": "CAM_BACK_LEFT",
}
#: y -> -y in the ego (or global) frame, and x -> -x in the camera frame.
MIRROR_Y = np.diag([1.0, -1.0, 1.0, 1.0])
MIRROR_CAM_X = np.diag([-1.0, 1.0, 1.0, 1.0])


def flip_camera(K: np.ndarray, T_ego_cam: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(K, T_ego_cam) of a camera whose image was flipped left-right, in the mirrored ego frame.

    A mirrored ego point p' = M_y p lands at u' = W - u: T' = M_y T M_camx, cx' = W - cx.
    """
    K2 = K.copy()
    K2[0, 2] = width - K[0, 2]
    return K2, MIRROR_Y @ T_ego_cam @ MIRROR_CAM_X
