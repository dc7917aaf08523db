"""Saving and loading ViP3D checkpoints: what training writes and inference reads.

    save_checkpoint(path, model, optimizer, scheduler, cfg, step, epoch, batch, seed)   # vip3d.train
    model, cfg = load_checkpoint(path, device)    # predict, inference, evaluate, probe, baselines

A checkpoint holds model, optimiser, scheduler, every RNG state and the position (epoch, batch) in
the data order (``RESUME_KEYS``), so ``--resume`` continues an interrupted run exactly. It is written
atomically (vip3d.files: temporary file + os.replace), so a crash never leaves half a checkpoint,
and read with the weights-only unpickler (vip3d.safe_load), so a file that asks to run code is
refused unread. A perception weights file (vip3d.weights) loads as a model too.
"""
from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch

from vip3d.config import ViP3DConfig, from_dict, to_dict
from vip3d.errors import UserError, first_line
from vip3d.files import atomic_path, temp_path
from vip3d.model import ViP3D, build_model
from vip3d.safe_load import safe_torch_load
from vip3d.weights import WEIGHTS_FORMAT, init_from_perception

CHECKPOINT = "checkpoint.pt"  # in a training run's folder
#: what ``save_checkpoint`` writes and ``--resume`` needs
RESUME_KEYS = ("model", "optimizer", "scheduler", "rng", "step", "epoch", "batch", "seed", "config")


def rng_state() -> dict:
    """Every RNG state a step could touch."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what ``rng_state`` saved."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(path: Path, model, optimizer, scheduler, cfg: ViP3DConfig, step: int, epoch: int,
                    batch: int, seed: int, elapsed_s: float = 0.0, rank_rng: list[dict] | None = None) -> None:
    """Write the checkpoint atomically; ``elapsed_s``: the run's wall-clock time so far, across resumes
    (what ``TrainRun.max_minutes`` limits); ``rank_rng``: every rank's ``rng_state()`` of a run under
    torchrun (rank 0's is also ``rng``)."""
    payload = {"format": 1, "model": model.state_dict(), "optimizer": optimizer.state_dict(),
               "scheduler": scheduler.state_dict(), "rng": rng_state(), "step": step, "epoch": epoch,
               "batch": batch, "seed": seed, "config": to_dict(cfg), "elapsed_s": elapsed_s}
    if rank_rng is not None and len(rank_rng) > 1:
        payload["rank_rng"] = rank_rng
    tmp = temp_path(path)
    try:
        with atomic_path(path):  # a full disk: the old checkpoint stays, no half a new one beside it
            torch.save(payload, tmp)
    except RuntimeError as err:  # torch's stream writer reports a failed write so, without errno
        raise UserError(f"cannot write the checkpoint {tmp} ({first_line(err)}: is the disk full?); "
                        f"{path} is kept as it was: free some space and rerun with --resume") from None


def check_device(device: str) -> None:
    """Raise UserError unless ``device`` names a torch device that works here (before a checkpoint is
    read onto it, so that a wrong name is not blamed on the checkpoint)."""
    try:
        torch.device(device)
    except RuntimeError:
        raise UserError(f"unknown torch device '{device}'; use cpu or cuda (cuda:N for the N-th GPU)") from None
    try:
        torch.empty(0, device=device)
    except Exception as err:  # AssertionError without CUDA, RuntimeError for a missing GPU, ...
        raise UserError(f"device '{device}' is not available here ({first_line(err)}); use cpu") from None


def read_checkpoint(path: Path, device: str = "cpu", required: tuple[str, ...] = ("config",)) -> dict:
    """The payload of a checkpoint or weights file, read onto ``device``; a file torch cannot read (cut
    short, random bytes) or one without the ``required`` entries raises UserError naming it, and
    one that asks to run code is refused unread (vip3d.safe_load)."""
    payload = safe_torch_load(path, map_location=device)
    if not isinstance(payload, dict):
        raise UserError(f"{path}: not a vip3d checkpoint: it holds a {type(payload).__name__}, not a checkpoint's dict")
    missing = [k for k in required if k not in payload]
    if missing:
        raise UserError(f"{path}: not a vip3d checkpoint: it lacks {', '.join(repr(k) for k in missing)}")
    return payload


def checkpoint_config(payload: dict, path: Path) -> ViP3DConfig:
    """The ViP3DConfig a checkpoint's payload holds; UserError naming ``path`` when it does not load."""
    try:
        return from_dict(payload["config"])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise UserError(f"{path}: not a vip3d checkpoint: its config does not load ({err})") from None


def load_checkpoint(path: str | Path, device: str = "cpu") -> tuple[ViP3D, ViP3DConfig]:
    """The trained model (eval mode, on ``device``) and its configuration; a perception weights
    file (vip3d/weights.py) gives a model whose tracker, map encoder and decoder are untrained."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: checkpoint not found")
    check_device(device)
    payload = read_checkpoint(path, device)
    cfg = checkpoint_config(payload, path)
    if payload.get("format") == WEIGHTS_FORMAT:  # perception weights: the rest of the model stays untrained
        torch.manual_seed(0)
        model = build_model(cfg.model).to(device)
        init_from_perception(model, path)
        return model.eval(), cfg
    if "model" not in payload:
        raise UserError(f"{path}: not a vip3d checkpoint: it lacks 'model'")
    model = build_model(cfg.model).to(device)
    load_model_state(model, payload["model"], path)
    return model.eval(), cfg


def load_model_state(model: ViP3D, state: dict, path: Path) -> None:
    """``model.load_state_dict(state)``; weights that do not fit (missing, unexpected, reshaped) raise
    UserError naming the checkpoint ``path`` and the first mismatch."""
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as err:
        first = str(err).splitlines()[1:2]
        raise UserError(f"{path}: its weights do not fit this version's model (the checkpoint is from an "
                        f"older or changed vip3d; train it again): {first[0].strip() if first else err}") from None
