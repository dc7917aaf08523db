"""A cheaper lit shader for pyrender: Lambert + ambient instead of PBR (see shaders/lambert.frag).

pyrender picks its shaders by file name (`mesh.vert` + `mesh.frag` for the lit pass) through its
renderer's `ShaderProgramCache`. We install a subclass that swaps only the fragment shader of the
lit pass for ours (an absolute path, so `os.path.join(shader_dir, ...)` leaves it alone); every
other program (segmentation, depth, flat) is pyrender's own. The cache is still keyed through the
fixed `OpenGL` proxy of gl_fixes, since the subclass inherits `get_program`.
"""
from __future__ import annotations

import os

import pyrender
from pyrender.shader_program import ShaderProgramCache

from renderers.gl_fixes import RendererSetupError

LAMBERT_FRAG = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shaders", "lambert.frag")


class LambertProgramCache(ShaderProgramCache):
    """pyrender's shader cache, with the lit pass's fragment shader replaced by a Lambert one."""

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        """As pyrender's, but `mesh.frag` resolves to renderers/shaders/lambert.frag."""
        if fragment_shader == "mesh.frag":
            fragment_shader = LAMBERT_FRAG
        return super().get_program(vertex_shader, fragment_shader, geometry_shader, defines)

    def size(self) -> int:
        """Number of compiled programs (the leak regression test watches this)."""
        return len(self._program_cache)


def install_lambert(offscreen: pyrender.OffscreenRenderer) -> LambertProgramCache:
    """Make `offscreen` use the Lambert lit shader; returns the new cache."""
    inner = getattr(offscreen, "_renderer", None)
    old = getattr(inner, "_program_cache", None)
    if not isinstance(old, ShaderProgramCache):
        raise RendererSetupError(
            f"pyrender {pyrender.__version__}: OffscreenRenderer._renderer._program_cache not found; "
            "renderers/shading.py was written for pyrender 0.1.45"
        )
    old.clear()
    cache = LambertProgramCache()
    inner._program_cache = cache
    return cache
