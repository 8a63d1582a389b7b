"""`cody sweep --address` on a real two-node Ray cluster: a node lost mid-sweep, the shared-root
check, and a cluster that starts under load and stops without touching anyone else's Ray."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pytest

from cody_tools.errors import UsageError
from cody_tools.sweep import check_shared_root

RAY = str(Path(sys.executable).parent / "ray")
TINY = ["--episode-length", "80", "--init-steps", "40", "--eval-every", "80", "--eval-episodes", "1",
        "--batch-size", "8", "--replay-capacity", "1000", "--hidden-dim", "32", "--num-filters", "8",
        "--latent-dim", "16", "--no-tensorboard", "--video-every", "0"]
# Ray's own start-up timeouts (the GCS port file and connection: 30 s by default; the raylet's),
# raised for a loaded 2-core machine; the readiness wait and the one retry below bound the rest. Ray starts its
# workers at niceness 15: beside busy processes they get a few percent of a core (importing torch
# then takes minutes), so the test's workers run at the niceness of everything else
START_ENV = {"RAY_gcs_server_port_wait_time_s": "120", "RAY_raylet_start_wait_time_s": "120",
             "RAY_worker_niceness": "0"}
START_TIMEOUT_S, READY_TIMEOUT_S = 240, 120
# ... and lowered to 2 s: a start that is to fail fails in about 20 s, not 2 minutes
FAIL_FAST = {name: "2" for name in ("RAY_gcs_server_port_wait_time_s", "RAY_gcs_rpc_server_connect_timeout_s",
                                    "RAY_gcs_rpc_server_reconnect_timeout_s", "RAY_gcs_server_request_timeout_seconds")}
# a driver that counts the alive nodes with CPUs: the cluster is ready when it prints the number wanted
READY = ("import sys, ray; ray.init(address=sys.argv[1], log_to_driver=False); "
         "print(sum(bool(n['Alive'] and n['Resources'].get('CPU')) for n in ray.nodes()))")
CLI = [sys.executable, "-c", "import sys; from cody_cli.main import main; sys.argv[0] = 'cody'; sys.exit(main())"]


# processes -----------------------------------------------------------------------------------------
def _processes() -> dict[int, tuple[int, str, str]]:
    """pid -> (parent pid, start time, command line) of every process /proc shows."""
    table = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            stat = (proc / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError):
            continue
        table[int(proc.name)] = (int(stat[1]), stat[19], cmd)
    return table


def _tree(marks: tuple[str, ...]) -> dict[int, str]:
    """pid -> start time of the Ray processes whose command line matches a mark (a regex), and of
    all their descendants (workers and agents rename themselves ``ray::...``: no mark is left)."""
    table, me = _processes(), os.getpid()
    found = {pid for pid, (_, _, cmd) in table.items()
             if pid != me and "ray" in cmd and any(re.search(m, cmd) for m in marks)}
    grew = True
    while grew:
        kids = {pid for pid, (ppid, _, _) in table.items() if ppid in found and pid != me} - found
        found |= kids
        grew = bool(kids)
    return {pid: table[pid][1] for pid in found}


def _alive(procs: dict[int, str]) -> dict[int, str]:
    """Those of ``procs`` still running (same pid, same start time: not a reused pid)."""
    now = _processes()
    return {pid: start for pid, start in procs.items() if pid in now and now[pid][1] == start}


def _kill(procs: dict[int, str], sig: int) -> None:
    for pid in _alive(procs):
        try:
            os.kill(pid, sig)
        except OSError:
            pass


def _stop_own_cluster(marks: tuple[str, ...], wait: float = 10.0) -> None:
    """End the processes of this test's cluster only: those whose command line names its temp
    dir or one of its ports, and their descendants (a researcher's own Ray is left alone)."""
    known = _tree(marks)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        known |= _tree(marks)
        _kill(known, sig)
        deadline = time.monotonic() + wait
        while _alive(known) and time.monotonic() < deadline:
            time.sleep(0.5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_mark(port: int) -> str:
    return rf"[:=]{port}(?!\d)"


# clusters ------------------------------------------------------------------------------------------
class ClusterStartError(RuntimeError):
    """`ray start` failed or the cluster never became ready; the message holds Ray's output."""


@dataclass
class Cluster:
    """A Ray cluster this test started: its address, temp dir, and the marks of its processes."""

    address: str
    temp: str
    marks: tuple[str, ...]
    node_ports: list[int]  # node-manager port of each node, head first

    def node_processes(self, index: int) -> dict[int, str]:
        """The raylet of node ``index`` and every process under it (its workers and agents)."""
        return _tree((rf"raylet .*--node_manager_port={self.node_ports[index]}(?!\d)",))

    def node_id(self, index: int) -> str:
        """Node ``index``'s Ray node ID, read off its raylet's command line."""
        for pid in self.node_processes(index):
            found = re.search(r"--node_id=([0-9a-f]+)", _processes().get(pid, (0, "", ""))[2])
            if found:
                return found.group(1)
        raise AssertionError(f"no raylet for node {index} of {self.address}")


def _ray_logs(temp: str, lines: int = 15) -> str:
    """The last lines of the Ray session's logs that say why a start failed."""
    logs = Path(temp) / "session_latest" / "logs"
    out = []
    for name in ("gcs_server.err", "gcs_server.out", "raylet.err", "raylet.out", "raylet.1.out"):
        if (logs / name).is_file():
            tail = (logs / name).read_text(errors="replace").splitlines()[-lines:]
            out.append(f"--- {logs / name} (last {len(tail)} lines)\n" + "\n".join(tail))
    return "\n".join(out)


def _ray_start(args: list[str], temp: str, timeouts: dict[str, str] = START_ENV) -> None:
    """`ray start ARGS`, with Ray's start-up timeouts ``timeouts`` (raised, by default).

    Raises:
        ClusterStartError: it exited non-zero or hung; with Ray's stdout, stderr and log tails.
    """
    try:
        res = subprocess.run([RAY, "start", *args], capture_output=True, text=True, timeout=START_TIMEOUT_S,
                             env={**os.environ, **timeouts})
    except subprocess.TimeoutExpired as exc:
        raise ClusterStartError(f"`ray start {' '.join(args)}` still running after {START_TIMEOUT_S} s\n"
                                f"{exc.stdout or ''}\n{exc.stderr or ''}\n{_ray_logs(temp)}") from None
    if res.returncode != 0:
        raise ClusterStartError(f"`ray start {' '.join(args)}` exited {res.returncode}\n--- stdout\n{res.stdout}\n"
                                f"--- stderr\n{res.stderr}\n{_ray_logs(temp)}")


def _wait_ready(address: str, nodes: int, temp: str) -> None:
    """Wait until ``nodes`` alive nodes with CPUs are registered (a real driver asks the GCS)."""
    deadline, seen = time.monotonic() + READY_TIMEOUT_S, ""
    while time.monotonic() < deadline:
        res = subprocess.run([sys.executable, "-c", READY, address], capture_output=True, text=True, timeout=120)
        seen = res.stdout.strip().splitlines()[-1:] if res.returncode == 0 else res.stderr[-2000:]
        if seen == [str(nodes)]:
            return
        time.sleep(1.0)
    raise ClusterStartError(f"cluster {address} not ready after {READY_TIMEOUT_S} s: {nodes} nodes wanted, "
                            f"last answer: {seen}\n{_ray_logs(temp)}")


def _start(nodes: int) -> Cluster:
    """A head and ``nodes - 1`` more node processes (1 CPU each), every port its own."""
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    head_only = [f"--dashboard-port={_free_port()}", f"--ray-client-server-port={_free_port()}"]
    cluster = Cluster(f"127.0.0.1:{port}", temp, (re.escape(temp + "/"), _port_mark(port)), [])
    common = ["--num-cpus=1", "--disable-usage-stats"]
    try:
        for i in range(nodes):
            cluster.node_ports.append(_free_port())
            node = [f"--node-manager-port={cluster.node_ports[-1]}", f"--dashboard-agent-listen-port={_free_port()}",
                    f"--metrics-export-port={_free_port()}", *common]
            if i == 0:
                _ray_start(["--head", f"--port={port}", f"--temp-dir={temp}", "--include-dashboard=false",
                            *head_only, *node], temp)
            else:
                _ray_start([f"--address={cluster.address}", *node], temp)
        _wait_ready(cluster.address, nodes, temp)
    except BaseException:
        _stop(cluster)
        raise
    return cluster


def _stop(cluster: Cluster) -> None:
    _stop_own_cluster(cluster.marks + tuple(_port_mark(p) for p in cluster.node_ports))
    shutil.rmtree(cluster.temp, ignore_errors=True)


@contextmanager
def own_cluster(nodes: int = 2, tries: int = 2) -> Iterator[Cluster]:
    """A cluster of ``nodes`` started for this test (a second try on fresh ports and a fresh temp
    dir if the first fails), and after it every one of its processes stopped, nothing else."""
    for attempt in range(1, tries + 1):
        try:
            cluster = _start(nodes)
            break
        except ClusterStartError as exc:
            if attempt == tries:
                pytest.fail(f"Ray cluster did not start ({tries} tries); the last:\n{exc}", pytrace=False)
            print(f"Ray cluster start, try {attempt} of {tries}, failed:\n{exc}", file=sys.stderr)
    try:
        yield cluster
    finally:
        _stop(cluster)


@pytest.fixture
def two_node_cluster() -> Iterator[Cluster]:
    """A head and a second node process (1 CPU each), as `ray start` makes them; stopped after."""
    with own_cluster(2) as cluster:
        yield cluster


# a node lost mid-sweep -------------------------------------------------------------------------------
def _steps(path: Path) -> list[int]:
    with path.open(newline="") as f:
        return [int(float(r["step"])) for r in csv.DictReader(f)]


def _attempts(run: Path) -> list[str]:
    """The node IDs (first 12 digits) that each attempt of a run logged in its sweep.log."""
    log = run / "sweep.log"
    text = log.read_text() if log.is_file() else ""
    return re.findall(r"^sweep: node \S+ \(([0-9a-f]{12})\)", text, flags=re.M)


def _wait_for(what: str, ready, proc: subprocess.Popen, timeout: float = 600.0):
    """Poll ``ready()`` until it returns something true; fail if the sweep ends first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = ready()
        if found:
            return found
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the sweep ended before {what}:\n{out}\n{err}")
        time.sleep(0.1)
    proc.kill()
    pytest.fail(f"no {what} after {timeout} s")


@pytest.mark.slow
def test_sweep_on_two_nodes_survives_losing_one(two_node_cluster, tmp_path):
    """Stop the second node (its raylet, workers and agents, by SIGKILL, as a machine dies) while
    its run trains: the run is resubmitted to the head, resumes from its last snapshot, and every
    log is whole; `cody report` counts each seed once."""
    steps, every = 400, 80
    root = tmp_path / "shared" / "sweep"
    elsewhere = tmp_path / "driver-cwd"
    elsewhere.mkdir()
    cmd = [*CLI, "sweep", "--tasks", "cartpole-swingup", "--methods", "pixel-sac", "--seeds", "1,2", "--steps",
           str(steps), "--root", str(root), "--address", two_node_cluster.address, "--cpus-per-run", "1", *TINY]
    runs = [root / f"cartpole-swingup-pixel-sac-seed{seed}" for seed in (1, 2)]
    lost_node = two_node_cluster.node_id(1)[:12]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=elsewhere)
    try:
        # the run on the second node, once it has a snapshot past step 0 (one is written at each evaluation)
        on_lost = _wait_for("a run on the second node", lambda: next(
            (r for r in runs if lost_node in _attempts(r)), None), proc)
        _wait_for(f"an evaluation at step {2 * every}", lambda: (on_lost / "eval.csv").is_file()
                  and _steps(on_lost / "eval.csv")[-1:] >= [2 * every], proc)
        at_loss = _steps(on_lost / "eval.csv")[-1]
        assert at_loss < steps, "the run ended before its node could be stopped"
        doomed = two_node_cluster.node_processes(1)
        _kill(doomed, signal.SIGKILL)
        out, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not _alive(doomed), "the second node's processes are gone"
    assert proc.returncode == 0, out + err
    state = json.loads((root / "sweep.json").read_text())["runs"]
    assert [r["state"] for r in state] == ["done", "done"], state
    lost = {r["run_dir"]: r["lost_nodes"] for r in state}
    assert len(lost[str(on_lost)]) == 1 and lost_node in lost[str(on_lost)][0], lost
    assert f"resubmitted after a lost node: {on_lost}" in out
    other = next(r for r in runs if r != on_lost)
    assert lost[str(other)] == []
    # the second attempt ran on the node left (the head: where the other run trained)
    assert _attempts(on_lost) == [lost_node, _attempts(other)[0]], (on_lost / "sweep.log").read_text()
    log = (on_lost / "sweep.log").read_text()
    resumed = re.findall(r"resuming from its snapshot \(eval.csv at env step (\d+)\)", log)
    assert len(resumed) == 1 and int(resumed[0]) >= every, "the second attempt resumed, not restarted"
    for run in runs:  # no gap and no step twice: the evaluations and the episodes of one unbroken run
        assert _steps(run / "eval.csv") == list(range(0, steps + 1, every)), run
        assert _steps(run / "train.csv") == list(range(every, steps + 1, every)), run
        assert (run / "encoder.pt").is_file() and (run / "policy.pt").is_file()
    assert not list(root.glob(".probe-*")), "probe files are cleaned up"
    assert not (elsewhere / "checkpoints").exists()
    report = subprocess.run([*CLI, "report", str(root), "--at", str(steps), "--no-paper"], capture_output=True,
                            text=True, timeout=300, cwd=elsewhere)
    assert report.returncode == 0, report.stdout + report.stderr
    with (root / "report" / "table.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["task"], r["step"], r["n_seeds"], r["n_runs"]) for r in rows] == [("cartpole-swingup", str(steps),
                                                                                 "2", "2")], rows


# the test cluster itself ---------------------------------------------------------------------------
@pytest.fixture
def researchers_ray() -> Iterator[dict[int, str]]:
    """A Ray head started outside the tests (its own port and temp dir, as a researcher's would
    be); yields its processes and stops them, by its own marks, after the test."""
    port, temp = _free_port(), tempfile.mkdtemp(prefix="ray", dir="/tmp")
    marks = (re.escape(temp + "/"), _port_mark(port))
    try:
        _ray_start(["--head", f"--port={port}", f"--temp-dir={temp}", "--include-dashboard=false",
                    f"--dashboard-port={_free_port()}", f"--ray-client-server-port={_free_port()}",
                    "--num-cpus=1", "--disable-usage-stats"], temp)
        procs = {pid: start for pid, start in _tree(marks).items() if re.search(marks[0], _processes()[pid][2])}
        yield procs
    finally:
        _stop_own_cluster(marks)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_a_ray_started_outside_the_test_outlives_the_test_cluster(researchers_ray):
    names = {pid: _processes()[pid][2].split()[0].rsplit("/", 1)[-1] for pid in researchers_ray}
    assert {"gcs_server", "raylet"} <= set(names.values()), names
    with own_cluster(2) as cluster:
        assert set(cluster.node_processes(1)).isdisjoint(researchers_ray)
        ours = _tree(cluster.marks)
        assert ours and set(ours).isdisjoint(researchers_ray)
    assert not _alive(ours), "every process of the test's cluster is stopped"
    assert _alive(researchers_ray) == researchers_ray, "the researcher's Ray is still running"


@pytest.mark.slow
def test_a_failed_ray_start_shows_rays_own_output(tmp_path):
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")
    try:
        with pytest.raises(ClusterStartError, match=r"(?s)exited [1-9].*--- stderr\n.*\S"):
            _ray_start([f"--address=127.0.0.1:{_free_port()}", "--num-cpus=1", "--disable-usage-stats"], temp,
                       FAIL_FAST)  # nobody listens there
    finally:
        shutil.rmtree(temp, ignore_errors=True)


# the shared-root check ---------------------------------------------------------------------------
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
    def wait(refs, num_returns, timeout=None):
        return refs, []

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


# a run lost more often than --node-retries -----------------------------------------------------------
def test_a_run_is_resubmitted_node_retries_times_then_failed(tmp_path):
    from cody_tools.sweep import RunSpec, _settle

    spec = RunSpec("cartpole-swingup", "pixel-sac", 1, str(tmp_path / "run"), state="running", step=160)
    lost = {"state": "failed", "error": "", "log": "sweep.log", "lost_node": "node 10.0.0.2 (0123456789ab)"}
    assert [_settle(spec, dict(lost), retries=2) for _ in range(2)] == [True, True]
    assert spec.state == "pending" and spec.lost_nodes == ["node 10.0.0.2 (0123456789ab) at env step 160"] * 2
    assert _settle(spec, dict(lost), retries=2) is False
    assert spec.state == "failed" and len(spec.lost_nodes) == 3
    assert spec.error == "its Ray node was lost 3 times (--node-retries 2); last: node 10.0.0.2 (0123456789ab)"
    done = RunSpec("cartpole-swingup", "pixel-sac", 2, str(tmp_path / "run2"), state="running")
    assert _settle(done, {"state": "done", "error": "", "log": "sweep.log"}, retries=0) is False
    assert done.state == "done" and done.lost_nodes == []
