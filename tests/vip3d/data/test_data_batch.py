"""FrameBatch / ClipBatch: .to(device) keeps dtypes and strings, cat concatenates along B."""
import dataclasses

import torch

from vip3d.data.batch import ClipBatch, FrameBatch


def _frame(b=1, n=6, h=4, w=5, m=3, p=2, s=4, f=8, token="t"):
    g = torch.Generator().manual_seed(b * 100 + m)
    r = lambda *shape: torch.rand(*shape, generator=g)  # noqa: E731
    return FrameBatch(
        images=r(b, n, 3, h, w), intrinsics=r(b, n, 3, 3), T_ego_cam=r(b, n, 4, 4),
        ego_to_image=r(b, n, 3, 4), T_global_ego=r(b, 4, 4),
        timestamp_s=torch.arange(b, dtype=torch.float64) + 1e9, gt_boxes=r(b, m, 9),
        gt_labels=torch.ones(b, m, dtype=torch.long), gt_instance=torch.arange(b * m).view(b, m),
        gt_valid=torch.ones(b, m, dtype=torch.bool), gt_future=r(b, m, 12, 2),
        gt_future_valid=torch.zeros(b, m, 12, dtype=torch.bool), gt_past=r(b, m, 4, 2),
        gt_past_valid=torch.ones(b, m, 4, dtype=torch.bool), gt_cues=torch.zeros(b, m, 3, dtype=torch.long),
        gt_cues_valid=torch.zeros(b, m, 3, dtype=torch.bool), map_polylines=r(b, p, s, f),
        map_valid=torch.ones(b, p, s, dtype=torch.bool),
        sample_token=[f"{token}{i}" for i in range(b)], scene_name=["scene"] * b)


def test_to_moves_every_tensor_and_keeps_dtypes():
    clip = ClipBatch([_frame(token=f"f{t}_") for t in range(3)])
    moved = clip.to("meta")
    for before, after in zip(clip.frames, moved.frames):
        for fld in dataclasses.fields(FrameBatch):
            x, y = getattr(before, fld.name), getattr(after, fld.name)
            if isinstance(x, torch.Tensor):
                assert y.device.type == "meta" and y.dtype == x.dtype and y.shape == x.shape
            else:
                assert y == x
    assert clip.frames[0].images.device.type == "cpu"  # the original is untouched
    assert moved.frames[0].timestamp_s.dtype == torch.float64


def test_cat_concatenates_along_batch():
    a, b = ClipBatch([_frame(b=1, token="a")] * 3), ClipBatch([_frame(b=2, token="b")] * 3)
    c = ClipBatch.cat([a, b])
    assert c.batch_size == 3 and c.num_frames == 3
    assert c.frames[0].images.shape == (3, 6, 3, 4, 5)
    assert c.frames[0].map_valid.shape == (3, 2, 4)
    assert c.frames[2].sample_token == ["a0", "b0", "b1"]
    torch.testing.assert_close(c.frames[1].gt_boxes[1:], b.frames[1].gt_boxes)
    torch.testing.assert_close(c.frames[1].gt_instance[:, 0], torch.tensor([0, 0, 3]))
