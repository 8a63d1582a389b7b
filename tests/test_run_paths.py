"""runs.py names every path inside a run folder, and the seed folders of a transfer."""

from __future__ import annotations

import pytest

from cody_tools import runs
from cody_tools.errors import UsageError


def test_every_path_of_a_run_folder_comes_from_runs(tmp_path):
    run = tmp_path / "cartpole-balance-cody-seed1"
    run.mkdir()
    (run / runs.ENCODER).write_bytes(b"")
    (run / runs.POLICY).write_bytes(b"")
    assert runs.analysis_dir(run) == runs.analysis_dir(run / runs.ENCODER) == run / "analysis"
    assert runs.rollout_cache_dir(run) == run / "analysis" / "cache"
    assert runs.analysis_dir(tmp_path / "drq.json") == tmp_path / "analysis"  # an external encoder's folder
    assert runs.tb_dir(run) == run / "tb"
    assert runs.policy_file(run) == run / runs.POLICY and runs.policy_file(run / "x.pt") == run / "x.pt"
    assert runs.encoder_file(run) == run / runs.ENCODER
    assert runs.sweep_dir("grid") == runs.ROOT / "sweeps" / "grid"


def test_a_transfer_seed_folder_needs_resume_or_force_once_it_exists(tmp_path):
    seed = runs.transfer_arm(tmp_path / "t", 1, "transfer").parent
    runs.prepare_seed_folder(seed, resume=False, force=False)
    assert seed.is_dir()
    with pytest.raises(UsageError, match="already exists; pass --resume to continue it or --force"):
        runs.prepare_seed_folder(seed, resume=False, force=False)
    runs.prepare_seed_folder(seed, resume=True, force=False)
    runs.prepare_seed_folder(seed, resume=False, force=True)
    with pytest.raises(UsageError, match="--resume and --force exclude each other"):
        runs.prepare_seed_folder(seed, resume=True, force=True)
