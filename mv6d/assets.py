"""Where the files shipped in ``assets/`` live (object models, textures, the default checkpoint).

A light module (no torch) so that command lines can name the defaults without importing the network.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS_DIR", "SHIPPED_CHECKPOINT"]

# mv6d/assets.py -> repository root; the editable install keeps the package in the checkout.
ASSETS_DIR: Path = Path(__file__).resolve().parents[1] / "assets"
"""The repository's ``assets/`` folder."""
SHIPPED_CHECKPOINT: Path = ASSETS_DIR / "checkpoints" / "mv6d_cpu_both_textures.pt"
"""The embedded default model: the ``cpu`` preset trained on MovingCam scenes rendered with both
texture sets (``assets/checkpoints/README.md``); ``launch.py``, the benchmarks, the results page
and the tests use it."""
