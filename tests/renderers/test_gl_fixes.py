"""The OpenGL fixes: numpy alias, stable context keys, and clear errors."""
import ctypes

import numpy as np
import pytest

from renderers import gl_fixes


def test_infty_alias_and_applied():
    import renderers.renderer  # noqa: F401  (applies the fixes)

    assert np.infty == np.inf
    assert gl_fixes.is_applied()
    import pyrender.shader_program as sp

    assert isinstance(sp.OpenGL.contextdata.getContext(), int)


def test_context_key_is_the_pointer_address():
    buf = ctypes.create_string_buffer(8)
    p1, p2 = ctypes.cast(buf, ctypes.c_void_p), ctypes.cast(buf, ctypes.POINTER(ctypes.c_char))
    assert p1 is not p2 and gl_fixes.context_key(p1) == gl_fixes.context_key(p2) == ctypes.addressof(buf)
    assert gl_fixes.context_key(5) == 5


def test_old_pyopengl_is_a_clear_error(monkeypatch):
    import OpenGL

    monkeypatch.setattr(OpenGL, "__version__", "3.1.0")
    with pytest.raises(gl_fixes.RendererSetupError, match="3.1.10"):
        gl_fixes.check_opengl()
