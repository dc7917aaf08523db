"""The head's projection and multi-view sampling against the dataset's calibration, on known points."""
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/vip3d: fake_nuscenes

from fake_nuscenes import RIG, camera_matrix, make_fake_nuscenes  # noqa: E402

from vip3d.data.config import DataConfig  # noqa: E402
from vip3d.data.dataset import ClipDataset  # noqa: E402
from vip3d.model.detr3d_head import project_points, sample_multiview  # noqa: E402


def test_projection_agrees_with_dataset_calibration(tmp_path):
    root = make_fake_nuscenes(tmp_path / "ds", num_scenes=1, num_samples=3)
    cfg = DataConfig(image_hw=(56, 100))
    frame = ClipDataset(root, "train", cfg)[0].frames[0]
    # a point 10 m along each camera's optical axis lands on its principal point (scaled to 100x56)
    for n, name in enumerate(cfg.cameras):
        f, cx, cy, t, _ = RIG[name]
        _, T = camera_matrix(name, (1600, 900))
        point = torch.tensor(T[:3, 3] + 10.0 * T[:3, 2], dtype=torch.float32)
        uv, depth = project_points(point.view(1, 1, 3), frame.ego_to_image)
        assert torch.allclose(uv[0, n, 0], torch.tensor([cx / 16.0, cy / (900 / 56)]), atol=1e-3)
        assert abs(depth[0, n, 0].item() - 10.0) < 1e-4
    # a point 1 m left and 0.5 m below the front camera's axis at 20 m: u = cx - f * 1/20, v = cy + f * 0.5/20
    f, cx, cy, t, _ = RIG["CAM_FRONT"]
    point = torch.tensor([[[t[0] + 20.0, t[1] + 1.0, t[2] - 0.5]]])
    uv, _ = project_points(point, frame.ego_to_image)
    expected = torch.tensor([(cx - f / 20.0) / 16.0, (cy + f * 0.5 / 20.0) / (900 / 56)])
    assert torch.allclose(uv[0, 0, 0], expected, atol=1e-3)


def test_bilinear_sampling_valid_views_and_average():
    # two cameras looking along +x, image 16x8, K = [[8, 0, 8], [0, 8, 4]]; features = column index * (camera + 1)
    K = torch.tensor([[8.0, 0, 8], [0, 8, 4], [0, 0, 1]])
    T = torch.eye(4)
    T[:3, :3] = torch.tensor([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # cam x = -ego y, cam y = -ego z, cam z = ego x
    e2i = (K @ torch.linalg.inv(T)[:3]).expand(1, 2, 3, 4)
    feat = torch.stack([torch.arange(16.0).expand(8, 16) * (c + 1) for c in range(2)]).view(1, 2, 1, 8, 16)
    # ego point (4, 1.25, 0): u = 8 - 8 * 1.25 / 4 = 5.5 -> pixel centre of column 5 -> value 5 (cam 0) and 10 (cam 1)
    # ego point (-4, 0, 0) is behind both cameras -> zeros
    points = torch.tensor([[[4.0, 1.25, 0.0], [-4.0, 0.0, 0.0]]])
    out = sample_multiview([feat], points, e2i, (8, 16), torch.ones(1, 2, 1))
    assert torch.allclose(out[0, :, 0], torch.tensor([7.5, 0.0]), atol=1e-5)  # mean of 5 and 10
