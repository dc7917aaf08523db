"""Reading the project's torch files without running anything in them.

Checkpoints, perception weights and predictor files hold tensors and plain data (dicts, lists,
tuples, numbers, strings) and, in a training checkpoint, numpy's RNG state (a uint32 array). So
every file is read with ``torch.load(..., weights_only=True)``, torch's restricted unpickler, with
only numpy's array reconstruction added (``torch.serialization.safe_globals``, for this call only).
A pickle that asks for anything else (``os.system``, ``builtins.exec``, a class's ``__reduce__``) is
refused before any of it runs.

    payload = safe_torch_load(path, map_location="cpu")   # raises UnsafeFileError / DamagedFileError
"""
from __future__ import annotations

import pickle
import re
import warnings
from pathlib import Path

import numpy as np
import torch

from vip3d.errors import UserError, first_line

try:  # numpy 2
    from numpy._core.multiarray import _reconstruct
except ImportError:  # numpy 1.x
    from numpy.core.multiarray import _reconstruct

#: what a numpy array in a checkpoint (np.random.get_state()'s key) needs besides torch's defaults
NUMPY_ARRAY_GLOBALS = [_reconstruct, np.ndarray, np.dtype, type(np.dtype(np.uint32))]


class UnsafeFileError(UserError):
    """The file asks the unpickler for a global a vip3d file never holds (a function to call)."""


class DamagedFileError(UserError):
    """torch cannot read the file (cut short, random bytes, pickle operations torch never writes)."""


def _refused_global(text: str) -> str | None:
    """The global (module.name) a weights-only failure names, if it is one ("GLOBAL posix.system")."""
    m = re.search(r"GLOBAL ([\w.]+)", text)
    return m.group(1) if m else None


def _reason(text: str) -> str:
    """What torch's weights-only unpickler stumbled on, without its advice around it."""
    m = re.search(r"WeightsUnpickler error: (.+)", text)
    if m:
        return m.group(1).split(". ")[0].strip()
    boilerplate = ("Weights only load failed", "Please file an issue", "Check the documentation", "(")
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    rest = [line for line in lines if not line.startswith(boilerplate)]
    return (rest or lines or ["unreadable"])[0]


def safe_torch_load(path: str | Path, map_location="cpu", what: str = "vip3d checkpoint"):
    """The object in a torch file, read with the weights-only unpickler (numpy arrays allowed).

    A file that asks for any other global (a function to call) raises UnsafeFileError; one that
    torch cannot read (damaged, random bytes, pickle operations torch never writes) DamagedFileError.
    Both name the file and ``what`` it should have been; in neither case has anything in it run.
    """
    try:
        with torch.serialization.safe_globals(NUMPY_ARRAY_GLOBALS), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Detected pickle protocol")  # a raw pickle: refused below
            return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 - a damaged file fails in many ways (zip, EOF, index errors)
        text = str(err)
        weights_only = isinstance(err, pickle.UnpicklingError) and "Weights only load failed" in text
        if weights_only and _refused_global(text):
            raise UnsafeFileError(f"{path}: refused, not loaded: a {what} holds only tensors and plain data, "
                                  f"this file asks for {_refused_global(text)}; nothing in it was run") from None
        reason = _reason(text) if weights_only else first_line(err)
        raise DamagedFileError(f"{path}: not a {what}: torch cannot read it ({reason}); "
                               "the file is damaged or not a checkpoint") from None
