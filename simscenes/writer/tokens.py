"""Deterministic record tokens: 32 hex digits, the md5 of a stable description of the record."""
from __future__ import annotations

import hashlib


def make_token(*parts: object) -> str:
    """Token of the record described by `parts` (e.g. ("sample", "scene-0003", 12)): same parts, same token."""
    text = "/".join(str(p) for p in parts)
    return hashlib.md5(text.encode("utf-8")).hexdigest()
