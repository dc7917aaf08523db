"""Files a hostile or careless sender could pass as a checkpoint (shared by the tests that refuse them)."""
from __future__ import annotations

import pickle
from pathlib import Path

import torch


class _WritesAFile:
    """Unpickled by a plain pickle loader, this runs code that writes ``marker``."""

    def __init__(self, marker: Path):
        self.code = f"open({str(marker)!r}, 'w').write('code ran')"

    def __reduce__(self):
        return (exec, (self.code,))


def write_code_running_checkpoint(path: Path, marker: Path, raw_pickle_protocol: int | None = None) -> None:
    """A checkpoint-shaped dict with a pickled call of exec in it: torch's zip format by default, a raw
    pickle of the given protocol otherwise (torch.load reads both)."""
    payload = {"format": 1, "config": {}, "model": {}, "step": 1, "hook": _WritesAFile(marker)}
    if raw_pickle_protocol is None:
        torch.save(payload, path)
    else:
        with open(path, "wb") as f:
            pickle.dump(payload, f, protocol=raw_pickle_protocol)
