"""Fixes that make pyrender 0.1.45 usable under OSMesa with numpy 2; applied by `renderers.renderer`.

Three pitfalls (DESIGN.md, "The renderer"):

1. numpy 2 removed `np.infty`, which pyrender still uses (e.g. `Mesh.bounds`): alias it to `np.inf`.
2. pyrender pins PyOpenGL 3.1.0, which cannot create an OSMesa core context
   (`OSMesaCreateContextAttribs`); 3.1.10+ must be installed after pyrender. Checked here with a
   clear error instead of a ctypes traceback deep inside the first render.
3. The shader-cache leak. `pyrender.shader_program.ShaderProgramCache.get_program` keys its cache on
   `OpenGL.contextdata.getContext()`. Under OSMesa that returns a *new* ctypes pointer object on
   every call, hashed by identity, so every draw misses the cache, compiles and links a fresh
   program and never frees the old one (about 250 ms per view and memory growing without bound).
   We key the cache on the integer address the pointer holds instead, which is stable for the
   lifetime of the context. The patch is minimal: only the name `OpenGL` inside the module
   `pyrender.shader_program` is replaced by a proxy whose `contextdata.getContext()` returns that
   integer; everything else is forwarded to the real PyOpenGL module, and no pyrender source is
   copied. If pyrender changes the function so that the pattern is gone, we fail loudly.

`apply()` is idempotent; `remove()` exists only so a regression test can prove the leak test bites.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys
import types

import numpy as np

REQUIRED_PYOPENGL = (3, 1, 10)
KNOWN_PYRENDER = "0.1.45"


class RendererSetupError(RuntimeError):
    """The OpenGL stack is missing or the wrong version; the message says how to fix it."""


def _version_tuple(text: str) -> tuple[int, ...]:
    parts = []
    for piece in text.split(".")[:3]:
        digits = "".join(ch for ch in piece if ch.isdigit())
        parts.append(int(digits) if digits else 0)
    return tuple(parts)


def context_key(context) -> int | object:
    """A stable, hashable key for a GL context handle: the address a ctypes pointer holds."""
    if context is None or isinstance(context, int):
        return context
    try:
        return ctypes.cast(context, ctypes.c_void_p).value or 0
    except (TypeError, ctypes.ArgumentError):
        # Not a ctypes pointer (another platform's handle): it is already a stable value there.
        return context


class _ContextData(types.SimpleNamespace):
    """Stands in for `OpenGL.contextdata` inside pyrender.shader_program."""

    def __init__(self, real):
        super().__init__()
        self._real = real

    def getContext(self, context=None):  # noqa: N802 (PyOpenGL's name)
        """The current context, as its integer address."""
        return context_key(self._real.getContext(context))

    def __getattr__(self, name):
        return getattr(self._real, name)


class _OpenGLProxy(types.ModuleType):
    """Stands in for the `OpenGL` package inside pyrender.shader_program; forwards everything else."""

    def __init__(self, real):
        super().__init__(real.__name__)
        self._real = real
        self.contextdata = _ContextData(real.contextdata)

    def __getattr__(self, name):
        return getattr(self._real, name)


_state = {"applied": False, "original": None}


def _ensure_platform() -> str:
    """Select OSMesa unless the user chose a platform; must happen before PyOpenGL picks one."""

    platform = os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    # llvmpipe starts one rasteriser thread per online CPU, even when this process may use fewer
    # (a worker pinned to one core then thrashes); match the CPUs we may actually run on.
    if hasattr(os, "sched_getaffinity"):
        os.environ.setdefault("LP_NUM_THREADS", str(len(os.sched_getaffinity(0))))
    loaded = sys.modules.get("OpenGL.platform")  # PyOpenGL reads the variable when this loads
    if loaded is not None and platform == "osmesa":
        chosen = type(getattr(loaded, "PLATFORM", None)).__name__
        if "OSMesa" not in chosen:
            raise RendererSetupError(
                f"PyOpenGL chose its {chosen} platform before PYOPENGL_PLATFORM=osmesa was set; "
                "export PYOPENGL_PLATFORM=osmesa or import renderers.renderer before OpenGL"
            )
    return platform


def check_opengl() -> None:
    """Fail with a clear message if PyOpenGL is too old or OSMesa is not installed."""
    platform = _ensure_platform()
    try:
        import OpenGL  # after _ensure_platform: PyOpenGL reads PYOPENGL_PLATFORM when first imported
    except ImportError as err:
        raise RendererSetupError(f"PyOpenGL is not installed ({err}); run scripts/setup.sh") from err
    if _version_tuple(OpenGL.__version__) < REQUIRED_PYOPENGL:
        raise RendererSetupError(
            f"PyOpenGL {OpenGL.__version__} cannot create OSMesa contexts; need >= "
            f"{'.'.join(map(str, REQUIRED_PYOPENGL))}: pip install 'PyOpenGL>=3.1.10' (after pyrender)"
        )
    if platform == "osmesa":
        if ctypes.util.find_library("OSMesa") is None:
            raise RendererSetupError("libOSMesa not found: apt-get install libosmesa6 (Debian/Ubuntu)")
        try:
            from OpenGL import osmesa  # noqa: F401 - loads libOSMesa: the check itself
        except Exception as err:  # PyOpenGL raises various errors when the library cannot load
            raise RendererSetupError(f"PyOpenGL cannot load OSMesa ({err}); apt-get install libosmesa6") from err


def apply() -> None:
    """Apply all fixes (idempotent). Call before creating any pyrender renderer."""
    if not hasattr(np, "infty"):
        np.infty = np.inf  # numpy 2 removed the alias; pyrender.mesh still uses it
    if _state["applied"]:
        return
    check_opengl()
    import pyrender  # after check_opengl: pyrender imports OpenGL on the platform set there
    import pyrender.shader_program as sp  # (the same)

    version = getattr(pyrender, "__version__", "?")
    cache_cls = getattr(sp, "ShaderProgramCache", None)
    get_program = getattr(cache_cls, "get_program", None)
    names = set(getattr(getattr(get_program, "__code__", None), "co_names", ()))
    if not {"OpenGL", "contextdata", "getContext"} <= names or not hasattr(sp, "OpenGL"):
        raise RendererSetupError(
            f"pyrender {version}: ShaderProgramCache.get_program no longer keys on "
            "OpenGL.contextdata.getContext(); renderers/gl_fixes.py was written for pyrender "
            f"{KNOWN_PYRENDER} and must be checked against this version"
        )
    _state["original"] = sp.OpenGL
    sp.OpenGL = _OpenGLProxy(sp.OpenGL)
    _state["applied"] = True


def remove() -> None:
    """Undo the shader-cache fix (tests only: shows that the leak regression test detects the leak)."""
    import pyrender.shader_program as sp  # loaded by apply() when anything is to undo

    if _state["applied"]:
        sp.OpenGL = _state["original"]
        _state["applied"] = False


def is_applied() -> bool:
    """Whether the shader-cache fix is currently in place."""
    return bool(_state["applied"])
