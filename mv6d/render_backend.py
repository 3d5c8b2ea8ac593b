"""Pick the PyOpenGL platform for offscreen rendering before pyrender is imported.

pyrender reads ``PYOPENGL_PLATFORM`` at import time: EGL (GPU or Mesa llvmpipe) is preferred,
OSMesa is the fallback. Call :func:`configure_offscreen` before ``import pyrender``.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import threading

_PROBE = (
    "import numpy, pyrender; s = pyrender.Scene(); "
    "s.add(pyrender.PerspectiveCamera(yfov=1.0), pose=numpy.eye(4)); "
    "r = pyrender.OffscreenRenderer(8, 8); r.render(s); r.delete()"
)


def _works(platform_name: str) -> bool:
    env = dict(os.environ, PYOPENGL_PLATFORM=platform_name)
    # A subprocess: a failed EGL context can leave PyOpenGL unusable in this process.
    probe = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60)
    return probe.returncode == 0


def offscreen_backend() -> str | None:
    """Return the first PyOpenGL platform ("egl", "osmesa") that renders offscreen, else None."""
    preferred = os.environ.get("PYOPENGL_PLATFORM")
    candidates = [preferred] if preferred else []
    candidates += [name for name in ("egl", "osmesa") if name != preferred]
    for name in candidates:
        if _works(name):
            return name
    return None


def configure_offscreen() -> str:
    """Set ``PYOPENGL_PLATFORM`` (if unset) to a working backend and return it.

    Raises:
        RuntimeError: when neither EGL nor OSMesa can render, naming the Debian packages to install.
    """
    if os.environ.get("PYOPENGL_PLATFORM"):
        return os.environ["PYOPENGL_PLATFORM"]
    backend = offscreen_backend()
    if backend is None:
        raise RuntimeError(
            "offscreen rendering is not available: neither EGL nor OSMesa works; "
            "install libegl1 libegl-mesa0 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa)"
        )
    os.environ["PYOPENGL_PLATFORM"] = backend
    return backend


GL_LOCK = threading.RLock()
"""Held around every offscreen render of the process: the OpenGL contexts are process-wide and
shared, so two threads must not render at once."""


def release_gl_context() -> None:
    """Make no OpenGL context current in this thread (call after a render, with GL_LOCK held).

    EGL binds a context to one thread at a time, and pyrender makes its context current before
    each render without releasing it afterwards, so a later render from another thread (a GUI
    callback, a worker) would fail with EGL_BAD_ACCESS. OSMesa has no such binding.
    """
    if os.environ.get("PYOPENGL_PLATFORM") != "egl":
        return
    from OpenGL import EGL

    if ctypes.cast(EGL.eglGetCurrentContext(), ctypes.c_void_p).value is None:
        return
    EGL.eglMakeCurrent(EGL.eglGetCurrentDisplay(), EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
