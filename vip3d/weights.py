"""Perception weights: exported from a perception-stage run, shipped with a checksum, loaded into a ViP3D.

    sha = export_weights("runs/perception/checkpoint.pt", "weights/perception-cues.pt")
    info = init_from_perception(model, "weights/perception-cues.pt")   # vip3d train --init

A weights file holds the perception part of a model (``PERCEPTION_PREFIXES``: backbone, FPN,
image head, DETR3D head and the detection queries) and the config it was trained with, nothing to
resume from. ``init_from_perception`` also reads a run's ``checkpoint.pt``. A folder of shipped
weights has a ``SHA256SUMS`` manifest (``sha256sum -c`` reads it): a file listed there is checked
before it is loaded, so a truncated download or a Git LFS pointer is one clear error.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import torch

from vip3d.config import ViP3DConfig, from_dict, to_dict
from vip3d.errors import UserError
from vip3d.files import atomic_path, write_text_atomic
from vip3d.safe_load import safe_torch_load

WEIGHTS_FORMAT = "vip3d-perception-weights/1"
MANIFEST = "SHA256SUMS"
#: the perception weights the demo, the notebook and `vip3d experiments` start from by default, by
#: model preset (a preset without shipped weights trains from scratch)
SHIPPED_PERCEPTION = {"cpu-small": Path(__file__).resolve().parents[1] / "weights" / "perception-cpu-small-cues.pt"}
#: the same run without cue supervision (the grid's "no-cue-init" model starts from it)
SHIPPED_PERCEPTION_NO_CUES = {"cpu-small": Path(__file__).resolve().parents[1] / "weights" / "perception-cpu-small.pt"}
#: state-dict keys of the perception part; everything else (tracker, map encoder, agent-map
#: attention, trajectory decoder) starts from scratch in a model initialised from them.
PERCEPTION_PREFIXES = ("backbone.", "fpn.", "head.", "image_aux.", "det_query", "det_ref_norm",
                       "proposal_query", "proposal_proj.")
#: perception modules of options that start from their own initialisation where the weights lack
#: them (built so that the model then detects as the weights do: HeadConfig.lamp_window's, and the
#: image head's HeadConfig.lamp_target map, which only feeds a loss)
FRESH_PERCEPTION_MODULES = (".lamp_window.", ".lamp_cue.")


def is_perception_key(key: str) -> bool:
    """Whether a state-dict key belongs to the perception part."""
    return key.startswith(PERCEPTION_PREFIXES)


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def manifest_entry(path: Path) -> str | None:
    """The sha256 that ``path``'s folder's SHA256SUMS lists for it (None: not listed / no manifest)."""
    manifest = path.parent / MANIFEST
    if not manifest.is_file():
        return None
    for line in manifest.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].lstrip("*") == path.name:
            return parts[0]
    return None


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], ViP3DConfig, str]:
    """The perception state dict, config and sha256 of a weights file or a run checkpoint.

    A file listed in its folder's SHA256SUMS must match it; any unreadable file is a UserError.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: perception weights not found")
    sha = file_sha256(path)
    expected = manifest_entry(path)
    if expected is not None and expected != sha:
        raise UserError(f"{path}: sha256 {sha[:12]}... does not match {path.parent / MANIFEST} ({expected[:12]}...): "
                        f"the file is damaged or not the shipped one (a Git LFS pointer?); fetch it again")
    payload = safe_torch_load(path, what="vip3d perception weights file or checkpoint")  # runs nothing in the file
    try:
        state, cfg = payload["model"], from_dict(payload["config"])
    except Exception as err:  # noqa: BLE001 - a list, a dict without the entries, a foreign config: one message
        raise UserError(f"{path}: not vip3d perception weights or a vip3d checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict):
        raise UserError(f"{path}: its 'model' entry is not a state dict")
    return {k: v for k, v in state.items() if is_perception_key(k)}, cfg, sha


def export_weights(checkpoint: str | Path, out: str | Path, update_manifest: bool = True) -> str:
    """Write the perception weights of a run's checkpoint to ``out`` (atomically) and list its sha256
    in ``out``'s folder's SHA256SUMS (replacing an older line for the same name); returns the sha256."""
    state, cfg, _ = read_weights(checkpoint)
    out = Path(out)
    with atomic_path(out) as tmp:
        torch.save({"format": WEIGHTS_FORMAT, "config": to_dict(cfg), "model": dict(sorted(state.items()))}, tmp)
    sha = file_sha256(out)
    if update_manifest:
        manifest = out.parent / MANIFEST
        lines = [line for line in (manifest.read_text().splitlines() if manifest.is_file() else [])
                 if line.split()[-1:] != [out.name]]
        lines = sorted(lines + [f"{sha}  {out.name}"], key=lambda line: line.split()[-1])
        write_text_atomic(manifest, "".join(line + "\n" for line in lines))
    return sha


def init_from_perception(model: torch.nn.Module, path: str | Path) -> dict:
    """Load the perception part of ``model`` from weights or a checkpoint at ``path``.

    Every perception key of ``model`` must be there with its shape, but those of
    FRESH_PERCEPTION_MODULES, which keep the model's own initialisation where the file lacks them;
    keys of the file that ``model`` lacks (a cue head the model does not have) are left out. Returns
    what was loaded: path, sha256, the number of tensors, the keys left out, the fresh keys.
    """
    state, _, sha = read_weights(path)
    target = {k: v for k, v in model.state_dict().items() if is_perception_key(k)}
    fresh = sorted(k for k in target if k not in state and any(m in k for m in FRESH_PERCEPTION_MODULES))
    target = {k: v for k, v in target.items() if k not in fresh}
    missing = sorted(k for k in target if k not in state)
    reshaped = sorted(k for k in target if k in state and tuple(state[k].shape) != tuple(target[k].shape))
    if missing or reshaped:
        def some(keys: list[str]) -> str:
            return ", ".join(keys[:4]) + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")
        what = ([f"missing {some(missing)}"] if missing else []) + \
               ([f"other shapes for {some(reshaped)}"] if reshaped else [])
        raise UserError(f"{path}: its perception weights do not fit this model ({'; '.join(what)}); "
                        f"train or pick a perception checkpoint with the same backbone and head config")
    model.load_state_dict({k: state[k] for k in target}, strict=False)
    return {"path": str(path), "sha256": sha, "tensors": len(target),
            "left_out": sorted(k for k in state if k not in target), "fresh": fresh}
