"""Checkpoints load with torch's weights-only unpickler: the project's own files load, a pickle that
would run code is refused with one line and runs nothing (every reader: checkpoints, weights, predictors)."""
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from hostile_files import write_code_running_checkpoint  # noqa: E402

from vip3d.baselines.predictor import PredictorConfig, TrajectoryPredictor, load_predictor, save_predictor  # noqa: E402
from vip3d.checkpoint import rng_state  # noqa: E402
from vip3d.errors import UserError  # noqa: E402
from vip3d.safe_load import DamagedFileError, UnsafeFileError, safe_torch_load  # noqa: E402
from vip3d.weights import SHIPPED_PERCEPTION, read_weights  # noqa: E402

REFUSED = "refused, not loaded: a {what} holds only tensors and plain data, this file asks for "


@pytest.mark.parametrize("protocol, error, message", [  # torch's zip format, raw pickles of two protocols
    (None, UnsafeFileError, REFUSED.format(what="vip3d checkpoint") + "exec; nothing in it was run"),
    (2, UnsafeFileError, REFUSED.format(what="vip3d checkpoint") + "exec; nothing in it was run"),
    (4, DamagedFileError, "not a vip3d checkpoint: torch cannot read it (Unsupported operand 149)"),  # FRAME
])
def test_a_code_running_pickle_is_refused_and_runs_nothing(tmp_path, capfd, protocol, error, message):
    evil, marker = tmp_path / "evil.pt", tmp_path / "code-ran"
    write_code_running_checkpoint(evil, marker, protocol)
    with pytest.raises(error) as err:
        safe_torch_load(evil)
    [line] = str(err.value).splitlines()
    assert line.startswith(f"{evil}: {message}")
    assert not marker.exists()
    assert capfd.readouterr().err == ""  # not even torch's warning about the protocol


def test_weights_and_predictor_readers_refuse_it_too(tmp_path):
    evil, marker = tmp_path / "evil.pt", tmp_path / "code-ran"
    write_code_running_checkpoint(evil, marker)
    with pytest.raises(UnsafeFileError, match="a vip3d perception weights file or checkpoint holds only tensors"):
        read_weights(evil)
    with pytest.raises(UnsafeFileError, match="a trajectory-predictor checkpoint holds only tensors"):
        load_predictor(evil)
    assert not marker.exists()


def test_the_projects_own_files_load_with_their_values(tmp_path):
    """A training checkpoint's RNG state (a numpy uint32 array) and a predictor round-trip exactly."""
    np.random.seed(3)
    payload = {"format": 1, "rng": rng_state(), "model": {"w": torch.arange(6.0).reshape(2, 3)},
               "config": {"train": {"lr": 1e-4, "milestones": (2, 3)}}, "step": 7}
    torch.save(payload, tmp_path / "ckpt.pt")
    back = safe_torch_load(tmp_path / "ckpt.pt")
    key = back["rng"]["numpy"][1]
    assert isinstance(key, np.ndarray) and key.dtype == np.uint32
    np.testing.assert_array_equal(key, payload["rng"]["numpy"][1])
    assert torch.equal(back["rng"]["torch"], payload["rng"]["torch"]) and back["step"] == 7
    assert back["config"] == payload["config"] and torch.equal(back["model"]["w"], payload["model"]["w"])
    model = TrajectoryPredictor(PredictorConfig())
    save_predictor(tmp_path / "pred.pt", model, {"steps": 3})
    loaded = load_predictor(tmp_path / "pred.pt")
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), loaded.state_dict().values()))


def test_shipped_weights_need_nothing_beyond_torchs_defaults():
    path = SHIPPED_PERCEPTION["cpu-small"]
    assert torch.serialization.get_unsafe_globals_in_checkpoint(path) == []
    state, cfg, _ = read_weights(path)
    assert state and cfg.model is not None


def test_random_bytes_are_damaged_not_unsafe(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(np.random.default_rng(1).bytes(2000).replace(b"P", b"Q"))
    with pytest.raises(DamagedFileError, match="not a vip3d checkpoint: torch cannot read it"):
        safe_torch_load(bad)
    assert issubclass(DamagedFileError, UserError) and issubclass(UnsafeFileError, UserError)
