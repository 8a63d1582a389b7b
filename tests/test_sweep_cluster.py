"""`cody sweep --address` on a real two-node Ray cluster, and the shared-root check."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from cody_tools.errors import UsageError
from cody_tools.sweep import check_shared_root

RAY = str(Path(sys.executable).parent / "ray")
TINY = ["--episode-length", "80", "--init-steps", "40", "--eval-every", "80", "--eval-episodes", "1",
        "--batch-size", "8", "--replay-capacity", "1000", "--hidden-dim", "32", "--num-filters", "8",
        "--latent-dim", "16", "--no-tensorboard"]


def _stop_own_cluster(marks: tuple[str, ...], wait: float = 30.0) -> None:
    """End the processes of this test's cluster only: those whose command line names its temp
    dir or its port (a researcher's own Ray on this machine is left alone)."""
    def own() -> list[int]:
        pids = []
        for proc in Path("/proc").iterdir():
            if not proc.name.isdigit() or int(proc.name) == os.getpid():
                continue
            try:
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if "ray" in cmd and any(m in cmd for m in marks):
                pids.append(int(proc.name))
        return pids

    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in own():
            try:
                os.kill(pid, sig)
            except OSError:
                pass
        deadline = time.monotonic() + wait
        while own() and time.monotonic() < deadline:
            time.sleep(0.5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def two_node_cluster():
    """A head and a second node process (1 CPU each), as `ray start` makes them; stopped after."""
    port = _free_port()
    common = ["--num-cpus=1", "--disable-usage-stats"]
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    try:
        subprocess.run([RAY, "start", "--head", f"--port={port}", f"--temp-dir={temp}",
                        "--include-dashboard=false", *common], check=True, capture_output=True, timeout=120)
        subprocess.run([RAY, "start", f"--address=127.0.0.1:{port}", *common], check=True,
                       capture_output=True, timeout=120)
        yield f"127.0.0.1:{port}"
    finally:
        _stop_own_cluster((temp, f":{port}", f"={port}"))
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_smoke_sweep_through_address_on_two_nodes(two_node_cluster, tmp_path):
    root = tmp_path / "shared" / "sweep"
    elsewhere = tmp_path / "driver-cwd"
    elsewhere.mkdir()
    cmd = [sys.executable, "-c", "import sys; from cody_cli.main import main; sys.argv[0] = 'cody'; sys.exit(main())",
           "sweep", "--tasks", "cartpole-swingup", "--methods", "pixel-sac", "--seeds", "1,2", "--steps", "160",
           "--root", str(root), "--address", two_node_cluster, "--cpus-per-run", "1", *TINY]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=elsewhere)
    assert res.returncode == 0, res.stdout + res.stderr
    state = json.loads((root / "sweep.json").read_text())
    assert [r["state"] for r in state["runs"]] == ["done", "done"]
    for seed in (1, 2):
        run = root / f"cartpole-swingup-pixel-sac-seed{seed}"
        assert (run / "encoder.pt").is_file() and (run / "eval.csv").is_file()
    assert not list(root.glob(".probe-*")), "probe files are cleaned up"
    assert not (elsewhere / "checkpoints").exists()


class _FakeRay:
    """Two nodes; node B's filesystem is its own (a folder the driver never reads)."""

    def __init__(self, private: Path) -> None:
        self.private = private

    def nodes(self):
        return [{"NodeID": "a" * 56, "Alive": True, "NodeManagerAddress": "10.0.0.1"},
                {"NodeID": "b" * 56, "Alive": True, "NodeManagerAddress": "10.0.0.2"}]

    def remote(self, **_):
        fake = self

        class Task:
            def __init__(self, fn):
                self.fn, self.node = fn, None

            def options(self, scheduling_strategy):
                self.node = scheduling_strategy.node_id
                return self

            def remote(self, path, token):
                if self.node.startswith("b"):  # node B writes into its own storage
                    path = str(fake.private / Path(path).name)
                return self.fn(path, token)

        return Task

    @staticmethod
    def get(refs, timeout=None):
        return refs


def test_root_that_a_node_does_not_share_is_refused(tmp_path):
    root = tmp_path / "root"
    with pytest.raises(UsageError, match=r"sweep root .* is not shared: 1 of 2 Ray nodes \(e\.g\. 10\.0\.0\.2\)"):
        check_shared_root(_FakeRay(tmp_path / "node-b"), root)
    assert not list(root.glob(".probe-*"))
    shared = _FakeRay(tmp_path / "node-b")
    shared.private = root  # now node B writes where the driver reads
    assert check_shared_root(shared, root) == 2
