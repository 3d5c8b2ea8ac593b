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
