"""ClipDataset / scene_frames / loaders on the fake dataset: ego-frame ground truth by hand."""
import math

import numpy as np
import pytest
import torch
from fake_nuscenes import cut_velocity_neighbours
from PIL import Image

from vip3d.data.config import MEAN_RGB, STD_RGB, DataConfig
from vip3d.data.dataset import ClipDataset, collate_clips, make_loader, scene_frames
from vip3d.data.nuscenes_reader import NuScenesReader

CFG = DataConfig(image_hw=(112, 200), max_agents=8, max_polylines=16)


@pytest.fixture(scope="module")
def val(fake_root_400):
    return ClipDataset(fake_root_400, "val", CFG)


def _row(frame, instance_name, reader):
    idx = reader.instance_index(instance_name)
    rows = (frame.gt_instance[0] == idx) & frame.gt_valid[0]
    assert rows.sum() == 1
    return int(torch.nonzero(rows)[0])


def test_clips_are_consecutive_keyframes(val):
    assert len(val) == 6 - 3 + 1
    assert val.clips[1] == ("sample_1_1", "sample_1_2", "sample_1_3")
    clip = val[1]
    assert clip.num_frames == 3 and clip.batch_size == 1
    assert [f.sample_token[0] for f in clip.frames] == list(val.clips[1])
    np.testing.assert_allclose(np.diff([f.timestamp_s.item() for f in clip.frames]), [0.5, 0.5])


def test_ground_truth_in_the_current_ego_frame(val):
    reader = val.reader
    frame = val[1].frames[1]  # scene 1, k = 2: ego at scene-frame x = 5, heading north globally
    # car_ahead, truck_late, ped, parked; car_gap is not annotated at k = 2, the cone is no class.
    assert frame.gt_valid[0].sum() == 4
    labels = {n: frame.gt_labels[0, _row(frame, f"inst_1_{n}", reader)].item()
              for n in ("car_ahead", "truck_late", "ped", "parked")}
    assert labels == {"car_ahead": 0, "truck_late": 0, "ped": 1, "parked": 0}
    i = _row(frame, "inst_1_car_ahead", reader)
    np.testing.assert_allclose(frame.gt_boxes[0, i].numpy(), [9, 0, 0.8, 1.9, 4.5, 1.6, 0, 4, 0], atol=1e-4)
    np.testing.assert_allclose(frame.gt_future[0, i, :3].numpy(), [[11, 0], [13, 0], [15, 0]], atol=1e-4)
    assert frame.gt_future_valid[0, i].tolist() == [True] * 3 + [False] * 9
    assert not frame.gt_future[0, i, 3:].any()
    # Past, oldest first: k = -2, -1 do not exist; k = 0 -> x = 10 - 5, k = 1 -> 12 - 5.
    assert frame.gt_past_valid[0, i].tolist() == [False, False, True, True]
    np.testing.assert_allclose(frame.gt_past[0, i].numpy(), [[0, 0], [0, 0], [5, 0], [7, 0]], atol=1e-4)
    j = _row(frame, "inst_1_ped", reader)
    np.testing.assert_allclose(frame.gt_boxes[0, j].numpy(), [10, -5, 0.9, 0.6, 0.7, 1.75, math.pi / 2, 0, 1], atol=1e-4)
    # Nearest first: the parked car (0, -4) is 4 m away, the closest agent.
    assert _row(frame, "inst_1_parked", reader) == 0
    assert frame.gt_instance[0, 0] == reader.instance_index("inst_1_parked")


def test_unknown_velocity_is_a_zero_target(fake_copy):
    # the reader's NaN (no neighbour in time) is taught as 0, like mmdet3d's nuScenes loader
    cut_velocity_neighbours(fake_copy)
    ds = ClipDataset(fake_copy, "val", CFG)
    frame = ds[0].frames[1]  # scene 1, k = 1: truck_late's lone box
    i = _row(frame, "inst_1_truck_late", ds.reader)
    assert torch.isfinite(frame.gt_boxes).all()
    assert frame.gt_boxes[0, i, 7:9].tolist() == [0.0, 0.0]
    assert frame.gt_boxes[0, _row(frame, "inst_1_car_ahead", ds.reader), 7:9].abs().sum() > 1  # known: kept


def test_gt_range_and_max_agents(fake_root_400):
    ds = ClipDataset(fake_root_400, "val", DataConfig(gt_range_m=8.0, max_agents=2))
    frame = ds[1].frames[1]
    # Within |x|, |y| <= 8: only parked (0, -4) and car_gap absent at k=2 -> just the parked car.
    assert frame.gt_valid[0].tolist() == [True, False]
    assert frame.gt_boxes.shape == (1, 2, 9)


def test_images_intrinsics_and_map(val, fake_root_400):
    frame = val[0].frames[0]
    assert frame.images.shape == (1, 6, 3, 112, 200) and frame.images.dtype == torch.float32
    mean, std = torch.tensor(MEAN_RGB).view(3, 1, 1), torch.tensor(STD_RGB).view(3, 1, 1)
    rgb = ((frame.images[0, 3] * std + mean) * 255).permute(1, 2, 0).numpy()
    info = NuScenesReader(fake_root_400).sample("sample_1_0")
    ref = np.asarray(Image.open(info.cameras["CAM_BACK"].path).convert("RGB").resize((200, 112), Image.BILINEAR))
    assert np.abs(rgb - ref).mean() < 3.0  # draft decoding at 1/2 scale vs full decode + resize
    K = info.cameras["CAM_BACK"].intrinsics
    np.testing.assert_allclose(frame.intrinsics[0, 3].numpy(), np.diag([0.5, 0.5, 1]) @ K, rtol=1e-6)
    assert frame.map_polylines.shape == (1, 16, 10, 8) and frame.map_valid.shape == (1, 16, 10)
    assert frame.map_valid.any()
    assert frame.T_global_ego.shape == (1, 4, 4)


def test_collate_and_loader(fake_root):
    ds = ClipDataset(fake_root, "train", CFG)
    batch = collate_clips([ds[0], ds[2]])
    assert batch.batch_size == 2 and batch.num_frames == 3
    assert batch.frames[2].gt_future.shape == (2, 8, 12, 2)
    assert batch.frames[0].sample_token == ["sample_0_0", "sample_0_2"]
    torch.testing.assert_close(batch.frames[1].images[1], ds[2].frames[1].images[0])
    orders = []
    for workers in (0, 1):
        loader = make_loader(ds, batch_size=2, shuffle=True, num_workers=workers, seed=3)
        orders.append([[b.frames[0].sample_token for b in loader] for _epoch in range(2)])
    assert orders[0] == orders[1]
    epoch0, epoch1 = orders[0]
    assert sorted(t for b in epoch0 for t in b) == ["sample_0_0", "sample_0_1", "sample_0_2", "sample_0_3"]
    assert epoch0 != epoch1  # a new permutation per epoch (4! = 24 orders; fixed by the seed)
    resumed = make_loader(ds, batch_size=2, shuffle=True, num_workers=0, seed=3)
    resumed.sampler.set_epoch(1)
    assert [b.frames[0].sample_token for b in resumed] == epoch1
    resumed.sampler.set_epoch(1, skip_items=2)  # resume after the first batch of epoch 1
    assert [b.frames[0].sample_token for b in resumed] == epoch1[1:]
    assert len(resumed.sampler) == 4  # the next pass is a full epoch 2 again


def test_preload_fills_the_frame_cache(fake_root):
    ds = ClipDataset(fake_root, "train", CFG)
    assert ds.preload() == 6  # every keyframe of scene-0000 once
    tiny = ClipDataset(fake_root, "train", DataConfig(frame_cache_mb=1))  # ~0.4 MiB per frame
    assert tiny.preload() == 2
    torch.testing.assert_close(tiny[3].frames[2].images, ds[3].frames[2].images)


def test_flip_augmentation_mirrors_everything(fake_root):
    plain = ClipDataset(fake_root, "val", CFG)
    aug = ClipDataset(fake_root, "val", DataConfig(image_hw=(112, 200), max_agents=8, max_polylines=16, augment=True))
    i = next(i for i in range(len(aug)) if aug.flipped(i))
    a, b = plain[i].frames[0], aug[(i, 0)].frames[0]
    torch.testing.assert_close(b.gt_boxes[..., [0, 2, 3, 4, 5, 7]], a.gt_boxes[..., [0, 2, 3, 4, 5, 7]])
    torch.testing.assert_close(b.gt_boxes[..., [1, 6, 8]], -a.gt_boxes[..., [1, 6, 8]])
    torch.testing.assert_close(b.gt_future[..., 1], -a.gt_future[..., 1])
    torch.testing.assert_close(b.map_polylines[..., [1, 3]], -a.map_polylines[..., [1, 3]])
    # Slot CAM_FRONT_RIGHT (1) now holds the mirrored CAM_FRONT_LEFT (2) image.
    torch.testing.assert_close(b.images[0, 1], a.images[0, 2].flip(-1))
    # A mirrored ego point projects, in the slot of the mirrored camera, to W - u.
    p = torch.tensor([8.0, 6.0, 0.5, 1.0], dtype=torch.float64)
    uvw_a = a.ego_to_image[0, 2].double() @ p
    uvw_b = b.ego_to_image[0, 1].double() @ (p * torch.tensor([1.0, -1, 1, 1], dtype=torch.float64))
    torch.testing.assert_close(uvw_b[0] / uvw_b[2], 200 - uvw_a[0] / uvw_a[2])
    torch.testing.assert_close(uvw_b[1] / uvw_b[2], uvw_a[1] / uvw_a[2])
    # Deterministic per (seed, epoch, index), different across epochs; the cache stays unflipped.
    draws = [[aug.flipped(j, e) for j in range(len(aug))] for e in range(6)]
    assert draws == [[aug.flipped(j, e) for j in range(len(aug))] for e in range(6)] and len(set(map(tuple, draws))) > 1
    torch.testing.assert_close(aug[(i, 0)].frames[0].gt_boxes, b.gt_boxes)
    unflipped = aug.builder.build(a.sample_token[0], flip=False)  # from the cache, not mirrored
    torch.testing.assert_close(unflipped.gt_boxes, a.gt_boxes)
    torch.testing.assert_close(unflipped.images, a.images)


def test_scene_frames_stream_in_order(fake_root):
    frames = list(scene_frames(fake_root, "all", CFG))
    assert [f.sample_token[0] for f in frames] == [f"sample_{s}_{k}" for s in range(2) for k in range(6)]
    assert all(f.batch_size == 1 for f in frames)
    assert [f.scene_name[0] for f in frames].count("scene-0001") == 6


def test_1600x900_records(fake_root_1600):
    ds = ClipDataset(fake_root_1600, "train", CFG)
    frame = ds[0].frames[0]
    assert frame.images.shape == (1, 6, 3, 112, 200)
    assert frame.intrinsics[0, 0, 0, 0].item() == pytest.approx(1266.42 / 8, rel=1e-6)
    assert frame.intrinsics[0, 0, 1, 2].item() == pytest.approx(491.51 * 112 / 900, rel=1e-6)
