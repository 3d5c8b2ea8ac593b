"""Test-wide settings."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One torch thread per test process: `make test` runs one pytest-xdist worker per core, the
    test tensors are small, and OpenMP threads that spin on busy cores make each step many times
    slower."""
    import torch

    torch.set_num_threads(1)
    yield


@pytest.fixture(scope="session")
def models():
    """The project's 11 object models (assets/models)."""
    from mv6d.data.models import load_object_models

    return load_object_models()


@pytest.fixture(scope="session")
def renderer():
    """One offscreen renderer per test process (creating one is slow)."""
    from mv6d.data.synth.render import SceneRenderer

    r = SceneRenderer()
    yield r
    r.close()
