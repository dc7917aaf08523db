"""bfloat16 image convolutions (model/precision.py): what is rounded, what is not, and that it trains."""
from dataclasses import replace

import pytest
import torch
from vip3d_synthetic import make_clip

from vip3d.config import CPU_SMALL, CPU_TINY, ImagePrecision, from_dict, load_config, to_dict
from vip3d.criterion import build_criterion
from vip3d.errors import UserError
from vip3d.model import build_model
from vip3d.model.precision import conv_layout, cpu_has_bf16_units, image_autocast, resolve_precision

BF16 = replace(CPU_TINY.model, image_precision=ImagePrecision.BFLOAT16)


def _pair():
    """The same weights once with float32 and once with bfloat16 image convolutions."""
    torch.manual_seed(0)
    f32 = build_model(CPU_TINY.model).eval()
    bf16 = build_model(BF16).eval()
    bf16.load_state_dict(f32.state_dict())
    return f32, bf16


def test_auto_means_bfloat16_only_on_a_cpu_with_bf16_units():
    cpu, meta = torch.device("cpu"), torch.device("meta")
    expected = ImagePrecision.BFLOAT16 if cpu_has_bf16_units() else ImagePrecision.FLOAT32
    assert resolve_precision(ImagePrecision.AUTO, cpu) is expected
    assert resolve_precision(ImagePrecision.AUTO, meta) is ImagePrecision.FLOAT32  # not a CPU
    assert resolve_precision(ImagePrecision.FLOAT32, cpu) is ImagePrecision.FLOAT32
    assert resolve_precision(ImagePrecision.BFLOAT16, cpu) is ImagePrecision.BFLOAT16
    with image_autocast(ImagePrecision.BFLOAT16, cpu):
        assert torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3)).dtype == torch.bfloat16
    with image_autocast(ImagePrecision.FLOAT32, cpu):
        assert torch.nn.functional.linear(torch.ones(2, 3), torch.ones(4, 3)).dtype == torch.float32
    assert CPU_SMALL.model.image_precision is ImagePrecision.AUTO
    assert CPU_TINY.model.image_precision is ImagePrecision.FLOAT32


def test_features_and_image_head_outputs_stay_float32_and_close():
    f32, bf16 = _pair()
    frame = make_clip(0, 1).frames[0]
    state = f32.tracker.initial_state(1, "cpu")
    with torch.no_grad():
        a, b = f32.forward_frame(frame, state), bf16.forward_frame(frame, state)
        fa, fb = f32.image_features(frame.images), bf16.image_features(frame.images)
    for x, y in zip(fa, fb):
        assert y.dtype == torch.float32
        assert not torch.equal(x, y)  # the convolutions did run in bfloat16 ...
        assert (x - y).norm() < 0.05 * x.norm()  # ... a few per mille of rounding per layer
    assert b.image.depth.dtype == b.codes[-1].dtype == torch.float32
    # the log depth comes out of a float32 1x1 conv: not a grid of bfloat16 values (spacing 1/64 at 3)
    depth = b.image.depth
    assert (depth != depth.bfloat16().float()).float().mean() > 0.9
    assert (a.image.depth - depth).abs().max() < 0.05
    assert torch.allclose(a.codes[-1], b.codes[-1], atol=0.1, rtol=0.05)


def test_bfloat16_training_steps_lower_the_loss_with_float32_weights():
    torch.manual_seed(0)
    model = build_model(BF16).train()
    crit = build_criterion(CPU_TINY.train.loss, model)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    clip = make_clip(0, 2)
    losses = []
    for _ in range(25):
        loss = crit(model, clip)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
        losses.append(float(loss.total.detach()))
    first = model.backbone.first_conv.weight
    assert first.dtype == torch.float32 and first.grad.dtype == torch.float32 and first.grad.abs().sum() > 0
    assert losses[-1] < 0.7 * losses[0]


def test_config_file_sets_the_precision_and_rejects_an_unknown_one(tmp_path):
    good = tmp_path / "good.json"
    good.write_text('{"model": {"image_precision": "bfloat16"}}')
    assert load_config(good, CPU_SMALL).model.image_precision is ImagePrecision.BFLOAT16
    bad = tmp_path / "bad.json"
    bad.write_text('{"model": {"image_precision": "float16"}}')
    with pytest.raises(UserError, match="image_precision"):
        load_config(bad, CPU_SMALL)
    # to_dict keeps the option; a checkpoint's config from before it runs as it did then (float32),
    # not with the preset's AUTO
    old = to_dict(replace(CPU_SMALL, model=replace(CPU_SMALL.model, image_precision=ImagePrecision.BFLOAT16)))
    assert from_dict(old).model.image_precision is ImagePrecision.BFLOAT16
    del old["model"]["image_precision"]
    assert from_dict(old).model.image_precision is ImagePrecision.FLOAT32


def test_image_layout_follows_the_mode_with_the_same_numbers():
    # the layout is oneDNN's speed-up, never a change of the model: channels-last (NHWC) in eval, NCHW
    # in training on a CPU, float32 or bfloat16 (precision.conv_layout); the same weights give the same features
    # either way, and the same gradients reach the first layer
    torch.manual_seed(0)
    cfg = replace(CPU_SMALL.model, image_precision=ImagePrecision.FLOAT32)
    model = build_model(cfg).eval()
    assert model.backbone.stem[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert not model.backbone.stem[0].weight.is_contiguous()
    nchw = build_model(cfg).train()
    nchw.load_state_dict(model.state_dict())
    stem = nchw.backbone.stem[0].weight
    assert stem.is_contiguous() and nchw.image_aux.trunk[0].weight.is_contiguous()
    images = make_clip(0, 1).frames[0].images
    levels, plain = model.image_features(images), nchw.image_features(images)
    assert levels[0].flatten(0, 1).is_contiguous(memory_format=torch.channels_last)
    assert plain[0].flatten(0, 1).is_contiguous()
    for x, y in zip(levels, plain):
        assert x.shape == y.shape and torch.allclose(x, y, atol=1e-4, rtol=1e-4)
    sum(f.square().mean() for f in levels).backward()
    sum(f.square().mean() for f in plain).backward()
    ga, gb = model.backbone.stem[0].weight.grad, nchw.backbone.stem[0].weight.grad
    assert ga.abs().sum() > 0 and torch.allclose(ga, gb, atol=1e-5, rtol=1e-3)
    # back to eval: the same parameter objects (an optimiser's), channels-last again
    nchw.eval()
    assert nchw.backbone.stem[0].weight is stem and stem.is_contiguous(memory_format=torch.channels_last)
    assert conv_layout(True, torch.device("cpu")) == torch.contiguous_format
    assert conv_layout(False, torch.device("cpu")) == torch.channels_last


def test_bfloat16_layouts_round_alike():
    # bfloat16 training runs NCHW, streaming NHWC (precision.conv_layout): the same convolutions,
    # rounded in another order: each layout's features within bfloat16's error of float32 (~1.5% mean
    # relative error measured on an AVX512-BF16 CPU) and of each other (~0.8%)
    torch.manual_seed(0)
    cfg = replace(CPU_SMALL.model, image_precision=ImagePrecision.BFLOAT16)
    train = build_model(cfg).train()
    stream = build_model(cfg).eval()
    exact = build_model(replace(cfg, image_precision=ImagePrecision.FLOAT32)).eval()
    stream.load_state_dict(train.state_dict())
    exact.load_state_dict(train.state_dict())
    assert train.image_layout == torch.contiguous_format and stream.image_layout == torch.channels_last
    images = make_clip(0, 1).frames[0].images
    with torch.no_grad():
        levels = zip(train.image_features(images), stream.image_features(images), exact.image_features(images))
    for nchw, nhwc, f32 in levels:
        scale = f32.abs().mean()
        assert (nchw - f32).abs().mean() < 0.04 * scale and (nhwc - f32).abs().mean() < 0.04 * scale
        assert (nchw - nhwc).abs().mean() < 0.04 * scale
