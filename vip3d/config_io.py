"""Reading config dataclasses from files and ``--set`` items, and writing them as dicts.

Generic over frozen config dataclasses (vip3d.config's): ``override`` applies a nested dict field by
field, typed by the dataclass's annotations (enums by value, lists as tuples, finite numbers), and
names the key path of anything it refuses.
"""
from __future__ import annotations

import enum
import json
import math
import tomllib
import typing
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

from vip3d.config_legacy import MOVED, RETIRED
from vip3d.errors import UserError


def load_config(path: str | Path, base):
    """``base`` overridden by the JSON (.json) or TOML (.toml) file at ``path``."""
    path = Path(path)
    try:
        text = path.read_bytes()
        overrides = tomllib.loads(text.decode()) if path.suffix == ".toml" else json.loads(text)
    except FileNotFoundError:
        raise UserError(f"{path}: config file not found") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a folder; give a .json or .toml config file") from None
    except OSError as err:
        raise UserError(f"{path}: cannot read the config file ({err.strerror})") from None
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise UserError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {err}") from None
    if not isinstance(overrides, dict):
        raise UserError(f"{path}: the top level must be a table/object")
    try:
        return override(base, overrides)
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"{path}: {err.args[0] if err.args else err}") from None


def parse_set(items: list[str]) -> dict:
    """``--set a.b=value`` items as one nested dict; each value is read as a TOML value (``2e-4``,
    ``true``, ``[112, 400]``, ``"separate"``) and, failing that, as a bare string (``separate``)."""
    out: dict = {}
    for item in items:
        key, sep, raw = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise UserError(f"--set {item!r}: give KEY=VALUE with a dotted key, e.g. --set train.lr=2e-4")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise UserError(f"--set {item!r}: '{part}' was given a value above and cannot hold keys")
        node[parts[-1]] = value
    return out


def apply_set(cfg, items: list[str] | None):
    """``cfg`` with the ``--set`` items applied (typed and checked as a config file's keys are)."""
    if not items:
        return cfg
    try:
        return override(cfg, parse_set(items))
    except (KeyError, TypeError, ValueError) as err:
        raise UserError(f"--set: {err.args[0] if err.args else err}") from None


def override(cfg, values: dict, prefix: str = ""):
    """A copy of dataclass ``cfg`` with ``values`` (nested dicts) applied; unknown keys raise KeyError."""
    hints = typing.get_type_hints(type(cfg))
    names = {f.name for f in fields(cfg)}
    changes = {}
    for key, value in values.items():
        path = f"{prefix}{key}"
        if key not in names:
            raise KeyError(f"unknown config key '{path}'{_legacy_hint(path)}")
        current = getattr(cfg, key)
        if is_dataclass(current):
            if not isinstance(value, dict):
                raise TypeError(f"config key '{path}' must be a table/object")
            changes[key] = override(current, value, prefix=f"{path}.")
        else:
            changes[key] = _coerce(value, hints[key], path)
    try:
        return replace(cfg, **changes)
    except ValueError as err:
        raise ValueError(f"{prefix.rstrip('.') or 'config'}: {err}") from None


def _coerce(value, hint, path: str):
    """``value`` (from JSON/TOML) converted to the field type ``hint`` (enums, tuples, numbers)."""
    origin = typing.get_origin(hint)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            raise ValueError(f"config key '{path}': '{value}' is not one of {[m.value for m in hint]}") from None
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise TypeError(f"config key '{path}' must be a list")
        args = typing.get_args(hint)
        item = args[0] if args else object
        return tuple(_coerce(v, item, path) for v in value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"config key '{path}' must be a number, got {value!r}")
        if not math.isfinite(value):  # JSON's NaN / Infinity, TOML's nan / inf: no field means them
            raise ValueError(f"config key '{path}' must be a finite number, got {value!r}")
        return float(value)
    if hint in (int, bool, str) and type(value) is not hint:
        raise TypeError(f"config key '{path}' must be {hint.__name__}, got {value!r}")
    return value


def to_dict(cfg) -> dict:
    """A JSON-ready nested dict of a config dataclass (enums by value, tuples as lists)."""
    out = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, enum.Enum):
            out[f.name] = v.value
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def changed(full: dict, base: dict) -> dict:
    """The entries of nested dict ``full`` that differ from ``base`` (same keys), nested alike."""
    out = {}
    for key, value in full.items():
        if isinstance(value, dict):
            sub = changed(value, base[key])
            if sub:
                out[key] = sub
        elif value != base[key]:
            out[key] = value
    return out


def _legacy_hint(path: str) -> str:
    """Where a key of an older version went, for the unknown-key message."""
    if path in MOVED:
        return f" (it moved to '{MOVED[path]}')"
    if path in RETIRED:
        return f" (removed: this version always uses {RETIRED[path]!r}; results/settings.md)"
    return ""
