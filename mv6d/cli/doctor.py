"""``mv6d doctor``: report what this machine offers to mv6d (versions, device, offscreen rendering)."""

from __future__ import annotations

import importlib
import platform


def doctor(render_check: bool = True) -> int:
    """Print library versions, the torch device and whether offscreen rendering works.

    Args:
        render_check: Try to create a pyrender offscreen context (EGL, then OSMesa).

    Returns:
        0 when everything mv6d needs imports, 1 otherwise.
    """
    print(f"python {platform.python_version()} on {platform.system()} {platform.machine()}")
    ok = True
    for name in ("numpy", "scipy", "torch", "trimesh", "open3d", "pybullet", "pyrender", "viser"):
        try:
            module = importlib.import_module(name)
            print(f"  {name:10s} {getattr(module, '__version__', '?')}")
        except Exception as exc:  # report every failure, then exit non-zero
            ok = False
            print(f"  {name:10s} FAILED to import: {exc}")
    try:
        import torch

        device = "cuda" if torch.cuda.is_available() else "cpu"
        print(f"torch device: {device} ({torch.get_num_threads()} threads)")
    except Exception:
        pass
    if render_check:
        from mv6d.render_backend import offscreen_backend

        backend = offscreen_backend()
        print(f"offscreen rendering: {backend or 'NOT AVAILABLE (install libegl1 or libosmesa6)'}")
        ok = ok and backend is not None
    return 0 if ok else 1
