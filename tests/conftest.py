import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

if importlib.util.find_spec("cody_tools") is None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


@pytest.fixture(scope="module")
def one_thread():
    """Tiny convs on 2 busy cores: thread hand-offs cost far more than the work."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def _tiny_run(tmp_path_factory, method: str) -> Path:
    from cody_tools import train
    from helpers import tiny_config

    run = tmp_path_factory.mktemp(f"smoke-{method}") / "run"
    train(tiny_config(method, steps=160, tensorboard=False), run)
    return run


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory) -> Path:
    """A tiny trained cody run folder (encoder.pt, policy.pt, ...), shared by the analysis tests."""
    return _tiny_run(tmp_path_factory, "cody")


@pytest.fixture(scope="session")
def state_run(tmp_path_factory) -> Path:
    """A tiny state-sac run folder: it has no pixel encoder."""
    return _tiny_run(tmp_path_factory, "state-sac")
