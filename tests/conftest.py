"""Test-wide settings."""

from __future__ import annotations

from pathlib import Path

import pytest

from mv6d.assets import SHIPPED_CHECKPOINT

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


@pytest.fixture(scope="session")
def shipped_checkpoint() -> Path:
    """The shipped cpu-preset checkpoint file."""
    return SHIPPED_CHECKPOINT


@pytest.fixture(scope="session")
def shipped_model(shipped_checkpoint):
    """The shipped network, loaded once per test process (inference restores its train flag)."""
    from mv6d.train.checkpoint import load_model

    return load_model(shipped_checkpoint)[0]


@pytest.fixture(scope="session")
def info(models):
    """Keypoints, radii, metric points and names of the models (``model_info``)."""
    from mv6d.data.objects import model_info

    return model_info(models)


@pytest.fixture(scope="module")
def pipeline(shipped_model, info):
    """A ``ScenePipeline`` of the shipped network, fresh in every module (it caches CNN maps)."""
    from workbench.pipeline import ScenePipeline

    return ScenePipeline(shipped_model, info)


@pytest.fixture(scope="session")
def movingcam_scene5(models, renderer):
    """MovingCam scene 5, synthesized (4 views)."""
    from mv6d.data.synth.scene import synthesize_scene

    return synthesize_scene("movingcam", 5, models, renderer=renderer).to_record()
