"""Benchmark (opt-in, --run-benchmark -s): data-loading time per clip on textured 400x224 JPEGs."""
import time

import numpy as np
import pytest
import torch
from fake_nuscenes import make_fake_nuscenes
from PIL import Image

from vip3d.data.config import DataConfig
from vip3d.data.dataset import ClipDataset, collate_clips


def _texture_images(root, seed=0):
    """Replace the fake gradients with busy images, closer to rendered scenes for the JPEG decoder."""
    rng = np.random.default_rng(seed)
    for path in sorted((root / "samples").glob("CAM_*/*.jpg")):
        w, h = Image.open(path).size
        coarse = rng.integers(0, 255, (h // 8 + 1, w // 8 + 1, 3), dtype=np.uint8)
        img = Image.fromarray(coarse).resize((w, h), Image.BICUBIC)
        noise = rng.integers(-20, 20, (h, w, 3))
        Image.fromarray(np.clip(np.asarray(img) + noise, 0, 255).astype(np.uint8)).save(path, quality=90)


@pytest.mark.benchmark
@pytest.mark.parametrize("src_wh,out_hw", [((400, 224), (112, 200)), ((400, 224), (224, 400)),
                                           ((1600, 900), (112, 200))])
def test_clip_loading_time(tmp_path, src_wh, out_hw):
    torch.set_num_threads(1)
    root = make_fake_nuscenes(tmp_path / "ds", num_scenes=1, num_samples=6, image_wh=src_wh)
    _texture_images(root)
    for cache_mb in (0, 512):
        ds = ClipDataset(root, "train", DataConfig(image_hw=out_hw, frame_cache_mb=cache_mb))
        ds.reader.sample(ds.clips[0][0])  # warm the reader
        times = []
        for _epoch in range(3):
            t0 = time.perf_counter()
            collate_clips([ds[i] for i in range(len(ds))])
            times.append((time.perf_counter() - t0) / len(ds) * 1e3)
        print(f"\n{src_wh[0]}x{src_wh[1]} -> {out_hw[1]}x{out_hw[0]}, cache {cache_mb} MiB: "
              f"ms per clip (3 frames x 6 cameras) by epoch {[round(t, 1) for t in times]}")
    assert times[-1] > 0
