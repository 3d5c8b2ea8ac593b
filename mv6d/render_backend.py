"""Pick the PyOpenGL platform for offscreen rendering before pyrender is imported.

pyrender reads ``PYOPENGL_PLATFORM`` at import time: EGL (GPU or Mesa llvmpipe) is preferred,
OSMesa is the fallback. Call :func:`configure_offscreen` before ``import pyrender``.
"""

from __future__ import annotations

import os
import subprocess
import sys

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
