import importlib.util
import os
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

if importlib.util.find_spec("cody_tools") is None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# The files that take about a minute or more on a 2-core machine, longest first (measured in one
# `make test` beside two training runs, 2026-12-24: 200 s down to 54 s). They run first:
# `make test` hands whole files to its two workers in collection order (--dist loadfile
# --no-loadscope-reorder), and a long file handed out last keeps one worker busy while the other
# has nothing left. A file missing here only runs in its alphabetical place.
LONG_FILES = (
    "test_graceful_stop.py", "test_browse_clients.py", "test_sweep_cluster.py", "test_sweep_report.py",
    "test_shipped_checkpoints.py", "test_markov_large.py", "test_train.py", "test_encoder_sources.py",
    "test_gym_sb3.py", "test_markov.py", "test_run_folder_safety.py", "test_markov_validation.py",
    "test_transfer.py",
)


def pytest_collection_modifyitems(items: list) -> None:
    """The long files first, each file's tests kept together and in their own order."""
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FILES)))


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
