"""The frozen-backbone feature cache: float16 features of the frozen weights, read back on the second
visit, keyed by weights and images, atomic and self-repairing; `vip3d train --feature-cache` trains all
but the backbone and FPN."""
import json
import sys
from pathlib import Path

import torch

torch.set_num_threads(1)

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fake_nuscenes

from fake_nuscenes import make_fake_nuscenes  # noqa: E402

from vip3d.cli import main  # noqa: E402
from vip3d.config import CPU_TINY  # noqa: E402
from vip3d.feature_cache import FeatureCache, FrozenFeatures, freeze_backbone  # noqa: E402
from vip3d.model import build_model  # noqa: E402

FAST = {"data": {"image_hw": [56, 100], "max_agents": 8, "max_polylines": 8},
        "train": {"checkpoint_every": 2, "warmup_steps": 1, "val_every": 0}}


def _model(seed: int = 0):
    torch.manual_seed(seed)
    return build_model(CPU_TINY.model).train()


def test_cache_returns_the_float16_features_and_reads_them_back(tmp_path, capsys):
    model = _model()
    images = torch.randn(2, 6, 3, 32, 64)
    with torch.no_grad():
        expected = [f.half().float() for f in model.image_features(images)]
    cache = FeatureCache(tmp_path, model)
    first = cache(images)
    assert (cache.hits, cache.misses) == (0, 2)
    assert [f.shape for f in first] == [f.shape for f in expected]
    assert all(a.dtype == torch.float32 and a.equal(b) for a, b in zip(first, expected))
    again = FeatureCache(tmp_path, model)  # another process: from disk
    second = again(images)
    assert (again.hits, again.misses) == (2, 0) and all(a.equal(b) for a, b in zip(second, first))
    assert json.loads((cache.dir / "cache.json").read_text())["weights_sha256"] == cache.weights_sha256
    files = sorted(cache.dir.glob("*/*.pt"))
    assert len(files) == 2 and not list(cache.dir.glob("*/.*.tmp*"))  # one per sample, no temporary left
    # a flipped image set is another key
    again(images.flip(-1))
    assert again.misses == 2
    # a damaged file is computed again and replaced, with one line on stderr
    files[0].write_bytes(b"not a torch file")
    fresh = FeatureCache(tmp_path, model)
    assert all(a.equal(b) for a, b in zip(fresh(images), first))
    assert (fresh.rebuilt, fresh.misses, fresh.hits) == (1, 1, 1)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unreadable" in err[0] and "computing it again" in err[0]
    assert FeatureCache(tmp_path, model)(images)[0].equal(first[0])  # repaired: now a hit


def test_other_frozen_weights_use_another_folder(tmp_path):
    a, b = _model(0), _model(1)
    assert FeatureCache(tmp_path, a).dir != FeatureCache(tmp_path, b).dir
    c = _model(0)
    c.head.layers[0].norm1.weight.data += 1  # a trained part other than backbone + FPN: the same features
    assert FeatureCache(tmp_path, a).dir == FeatureCache(tmp_path, c).dir
    c.fpn.lateral[0].bias.data += 1
    assert FeatureCache(tmp_path, a).dir != FeatureCache(tmp_path, c).dir


def test_frozen_model_takes_no_gradient_in_backbone_and_fpn(tmp_path):
    model = _model()
    freeze_backbone(model, tmp_path)
    images = torch.randn(1, 6, 3, 32, 64)
    feats = model.feature_source(images)
    assert all(not f.requires_grad for f in feats)
    assert all(not p.requires_grad for p in (*model.backbone.parameters(), *model.fpn.parameters()))
    assert all(p.requires_grad for p in model.head.parameters())
    # the frozen trunk only runs forward: in the forward's layout (channels-last) in training too,
    # the trained image head in the training one (NCHW), and so after a switch of mode
    for mode in (True, False, True):
        model.train(mode)
        assert model.backbone.stem[0].weight.is_contiguous(memory_format=torch.channels_last)
        assert model.image_aux.trunk[0].weight.is_contiguous() == mode


def _perception_checkpoint(tmp_path: Path) -> tuple[list[str], Path]:
    """The `vip3d train` arguments of a fake dataset, and a one-step perception checkpoint to --init from."""
    make_fake_nuscenes(tmp_path / "ds")
    (tmp_path / "fast.json").write_text(json.dumps(FAST))
    common = ["train", "--data", str(tmp_path / "ds"), "--preset", "cpu-tiny", "--config", str(tmp_path / "fast.json")]
    assert main(common + ["--out", str(tmp_path / "p"), "--max-steps", "1", "--stage", "perception"]) == 0
    return common, tmp_path / "p" / "checkpoint.pt"


def test_train_with_feature_cache_changes_all_but_backbone_and_fpn(tmp_path, capsys):
    common, init = _perception_checkpoint(tmp_path)
    # without --init there is nothing pretrained to freeze: one line, exit 2
    assert main(common + ["--out", str(tmp_path / "bad"), "--feature-cache", str(tmp_path / "fc")]) == 2
    assert "give --init" in capsys.readouterr().err
    assert main(common + ["--out", str(tmp_path / "run"), "--init", str(init), "--feature-cache",
                          str(tmp_path / "fc"), "--max-steps", "3"]) == 0
    start = torch.load(init, weights_only=False)["model"]
    end = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["model"]
    frozen = [k for k in start if k.startswith(("backbone.", "fpn."))]
    assert frozen and all(torch.equal(start[k], end[k]) for k in frozen)
    assert not torch.equal(start["head.layers.0.norm1.weight"], end["head.layers.0.norm1.weight"])
    assert len(list((tmp_path / "fc").glob("*/*/*.pt"))) >= 3  # the frames of 3 steps' clips
    # resumed: the cache keys on the weights in the checkpoint, the same folder
    assert main(common + ["--out", str(tmp_path / "run"), "--resume", "--feature-cache", str(tmp_path / "fc"),
                          "--max-steps", "4"]) == 0
    assert len(list((tmp_path / "fc").iterdir())) == 1
    # a file where the cache folder should be: one line, exit 2
    (tmp_path / "file").write_text("x")
    assert main(common + ["--out", str(tmp_path / "run2"), "--init", str(init), "--feature-cache",
                          str(tmp_path / "file")]) == 2
    assert "must be a folder" in capsys.readouterr().err and not (tmp_path / "run2").exists()


def test_frozen_features_without_files_are_the_cache_s_numbers(tmp_path):
    model = _model()
    images = torch.randn(2, 6, 3, 32, 64)
    computed = FrozenFeatures(model)(images)
    cached = FeatureCache(tmp_path, model)(images)
    assert all(a.dtype == torch.float32 and a.equal(b) for a, b in zip(computed, cached))
    model.backbone.train()
    assert model.backbone.training  # the features are the eval-mode ones; the modes are given back


def _losses(run: Path) -> list[float]:
    return [json.loads(line)["loss"] for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_train_freeze_backbone_trains_the_rest_without_files_and_a_resume_keeps_it(tmp_path, capsys):
    common, init = _perception_checkpoint(tmp_path)
    assert main(common + ["--out", str(tmp_path / "bad"), "--freeze-backbone"]) == 2
    assert "--freeze-backbone freezes a pretrained backbone" in capsys.readouterr().err
    start = torch.load(init, weights_only=False)["model"]
    frozen_keys = [k for k in start if k.startswith(("backbone.", "fpn."))]

    run = tmp_path / "run"
    assert main(common + ["--out", str(run), "--init", str(init), "--freeze-backbone", "--max-steps", "2"]) == 0
    assert json.loads((run / "init.json").read_text())["frozen_backbone"] is True
    # resumed without the flag: still frozen (init.json), the frozen tensors as loaded
    assert main(common + ["--out", str(run), "--resume", "--max-steps", "4"]) == 0
    end = torch.load(run / "checkpoint.pt", weights_only=False)["model"]
    assert frozen_keys and all(torch.equal(start[k], end[k]) for k in frozen_keys)
    assert not torch.equal(start["head.layers.0.norm1.weight"], end["head.layers.0.norm1.weight"])
    assert not list(run.rglob("*/*.pt")) and sorted(p.name for p in run.iterdir()) == \
        ["checkpoint.pt", "init.json", "metrics.jsonl"]

    # the feature cache gives the same losses, step for step (both read float16 levels; the same
    # 4-step schedule, uninterrupted)
    for name, flags in (("computed", ["--freeze-backbone"]), ("cached", ["--feature-cache", str(tmp_path / "fc")])):
        assert main(common + ["--out", str(tmp_path / name), "--init", str(init), "--max-steps", "4", *flags]) == 0
    assert _losses(tmp_path / "cached") == _losses(tmp_path / "computed") and len(_losses(tmp_path / "cached")) == 4

    # a run started with its backbone training cannot be resumed frozen: one line, exit 2
    full = tmp_path / "full"
    assert main(common + ["--out", str(full), "--init", str(init), "--max-steps", "1"]) == 0
    assert json.loads((full / "init.json").read_text())["frozen_backbone"] is False
    capsys.readouterr()
    assert main(common + ["--out", str(full), "--resume", "--freeze-backbone", "--max-steps", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "started with its backbone and FPN training" in err[0]
