"""The head's projection and multi-view sampling against the dataset's calibration, on known points."""
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/vip3d: fake_nuscenes

from fake_nuscenes import RIG, camera_matrix, make_fake_nuscenes  # noqa: E402
from vip3d_synthetic import make_frame  # noqa: E402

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


def _grid_sample_reference(features, points_ego, ego_to_image, image_hw, level_weights):
    """sample_multiview as it was written with F.grid_sample over every camera (the reference)."""
    import torch.nn.functional as F

    b, n = ego_to_image.shape[:2]
    uv, depth = project_points(points_ego, ego_to_image)
    grid = torch.stack([uv[..., 0] / image_hw[1] * 2 - 1, uv[..., 1] / image_hw[0] * 2 - 1], dim=-1)
    valid = (depth > 0.1) & (grid.abs() <= 1).all(dim=-1)
    sampled = 0
    for level, feat in enumerate(features):
        c, h, w = feat.shape[2:]
        out = F.grid_sample(feat.reshape(b * n, c, h, w), grid.reshape(b * n, -1, 1, 2), mode="bilinear",
                            padding_mode="zeros", align_corners=False)
        sampled = sampled + out.reshape(b, n, c, -1).permute(0, 1, 3, 2) * level_weights[:, None, :, level, None]
    mask = valid.unsqueeze(-1).to(sampled.dtype)
    return (sampled * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1.0)


def test_sampling_equals_grid_sample_with_its_gradients():
    # two samples of six cameras, three levels, points all around (many near image borders, some
    # behind every camera, some seen by two): values and gradients as grid_sample gives them
    torch.manual_seed(0)
    frame = make_frame(0, hw=(32, 64))
    e2i = torch.cat([frame.ego_to_image, frame.ego_to_image.flip(1)])
    feats = [torch.randn(2 * 6, 5, h, w).contiguous(memory_format=torch.channels_last).reshape(2, 6, 5, h, w)
             .requires_grad_() for h, w in ((8, 16), (4, 8), (2, 4))]
    points = torch.cat([torch.rand(2, 300, 2) * 60 - 30, torch.rand(2, 300, 1) * 3 - 1], -1).requires_grad_()
    lw = torch.rand(2, 300, 3).requires_grad_()
    inputs = [*feats, points, lw]
    outs = []
    for fn in (_grid_sample_reference, sample_multiview):
        out = fn(feats, points, e2i, (32, 64), lw)
        grads = torch.autograd.grad((out * torch.linspace(-1, 1, out.numel()).view_as(out)).sum(), inputs)
        outs.append((out, grads))
    (ref, ref_grads), (new, new_grads) = outs
    assert (ref == 0).all(dim=-1).any() and (ref != 0).all(dim=-1).any()  # unseen points and seen ones
    assert torch.allclose(new, ref, atol=1e-5)
    for a, b in zip(new_grads, ref_grads):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


def test_clip_loss_and_gradients_equal_those_of_the_grid_sample_path(monkeypatch):
    # the whole criterion on a 3-frame clip (cpu-tiny with keypoints, the image head and proposals):
    # the same loss terms and parameter gradients as with the grid_sample sampler, to float tolerance
    from dataclasses import replace

    from vip3d_synthetic import make_clip

    import vip3d.model.detr3d_head as detr3d_head
    from vip3d.config import CPU_TINY
    from vip3d.criterion import build_criterion
    from vip3d.model import build_model

    cfg = replace(CPU_TINY.model, head=replace(CPU_TINY.model.head, keypoints=True, image_aux=True))
    runs = []
    for sampler in (_grid_sample_reference, sample_multiview):
        monkeypatch.setattr(detr3d_head, "sample_multiview", sampler)
        torch.manual_seed(0)
        model = build_model(cfg)
        crit = build_criterion(CPU_TINY.train.loss, model)
        loss = crit(model, make_clip(0, 3))
        loss.total.backward()
        runs.append((loss, {k: p.grad for k, p in model.named_parameters() if p.grad is not None}))
    (ref, ref_grads), (new, new_grads) = runs
    assert ref.num_matched == new.num_matched > 0
    assert set(ref.terms) == set(new.terms) and all(abs(ref.terms[k] - new.terms[k]) < 1e-4 for k in ref.terms)
    assert ref_grads.keys() == new_grads.keys() and "head.layers.0.out_proj.weight" in ref_grads
    for k in ref_grads:
        assert torch.allclose(new_grads[k], ref_grads[k], atol=1e-4, rtol=1e-3), k
