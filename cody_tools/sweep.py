"""`cody sweep`: a grid of training runs (tasks x methods x seeds) as Ray tasks.

Each run is one Ray task that calls the same ``train()`` as `cody train` and writes the usual
run folder under the sweep root. Finished runs are skipped; interrupted ones resume from
their snapshot; a sweep never deletes results: a run that has some and no snapshot (removed to
save disk) is skipped and reported; a failed run is reported with its error and log, and the others go on. A run
whose Ray node is lost is resubmitted to the nodes left and resumes from its last snapshot.
"""

from __future__ import annotations

import io
import json
import uuid
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from .config import PRESETS, make_config
from .errors import UsageError
from .fileio import atomic_write_text
from . import runs
from .method_table import METHODS
from .options import SEED, check_fields, option
from .stopping import StopRequest, parse_duration
from .tasks import get_task, task_names

STATES = ("pending", "running", "done", "skipped", "stopped", "failed")


@dataclass
class SweepConfig:
    """Options of ``run_sweep`` (and `cody sweep`)."""

    tasks: list[str] = option(..., "Comma-separated tasks, e.g. cartpole-swingup,walker-walk.", comma_list=True,
                              choices=task_names)
    methods: list[str] = option(..., f"Comma-separated methods, of: {', '.join(METHODS)}.", comma_list=True,
                                choices=lambda: METHODS)
    seeds: list[int] = option([1, 2, 3, 4, 5], "Seeds: 1-5, or 1,2,3.", parse=lambda t: parse_seeds(t), **SEED)
    steps: int | None = option(None, "Environment steps per run (default: the preset's).", low=0)
    preset: str = option("paper", f"Training preset of every run: {', '.join(PRESETS)}.",
                         choices=lambda: PRESETS)
    root: str | None = option(None, "Sweep folder (default: checkpoints/sweeps/<name>).", path="out")
    address: str | None = option(None, "auto or ray://HOST:PORT to join a cluster (default: start Ray locally).")
    gpus_per_run: float = option(0.0, "GPUs per run; fractions share a card (e.g. 0.5).", low=0, high=64)
    cpus_per_run: float = option(2.0, "CPUs per run.", above=0, high=1024)
    max_concurrent: int | None = option(None, "At most this many runs at once.", low=1)
    time_limit: str | None = option(None, "Stop the sweep gracefully before this much wall time (2h45m, 90m, "
                                    "3600s): each running run writes a snapshot and stops, runs not started wait, "
                                    "and the sweep exits with 75; the same command continues them. SIGTERM, "
                                    "SIGUSR1 and a first Ctrl-C stop it the same way.",
                                    check=lambda t: parse_duration(t))
    node_retries: int = option(3, "Times a run is resubmitted after its Ray node is lost (it resumes from its "
                               "last snapshot).", low=0)
    overrides: dict[str, Any] = option({}, "TrainConfig fields for every run (the CLI's config options).", cli=False)

    def validate(self) -> None:
        """Raise UsageError on the first bad option."""
        check_fields(self)  # each option's declared rule (options.py)
        if not self.tasks or not self.methods or not self.seeds:
            raise UsageError("a sweep needs at least one task, one method and one seed")
        # unknown task, method, preset, field or a bad value: an error before anything starts
        for t in self.tasks:
            for m in self.methods:
                make_config(self.preset, task=t, method=m, steps=self.steps, **self.overrides).validate()


@dataclass
class RunSpec:
    """One run of the grid and its state."""

    task: str
    method: str
    seed: int
    run_dir: str
    state: str = "pending"
    error: str = ""
    log: str = ""
    step: int = 0
    last_eval: float | None = None
    # each Ray node lost under this run: "node <ip> (<id>) at env step <N>"
    lost_nodes: list[str] = field(default_factory=list)


def parse_seeds(text: str) -> list[int]:
    """'1-5' -> [1..5]; '1,3,7' -> [1, 3, 7]; mixtures like '1-3,9' work too."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds += range(lo, hi + 1)
            elif part:
                seeds.append(int(part))
    except ValueError:
        raise UsageError(f"seeds '{text}' are not a list like 1-5 or 1,2,3") from None
    if not seeds:
        raise UsageError(f"seeds '{text}' name no seed")
    return list(dict.fromkeys(seeds))


def default_root(cfg: SweepConfig) -> Path:
    name = f"{'+'.join(cfg.tasks)}_{'+'.join(cfg.methods)}_s{cfg.seeds[0]}-{cfg.seeds[-1]}_{cfg.preset}"
    return runs.sweep_dir(name)


def plan(cfg: SweepConfig) -> tuple[Path, list[RunSpec]]:
    """Validate the grid and list its runs (task-major)."""
    cfg.validate()
    tasks = [get_task(t).name for t in cfg.tasks]
    # absolute: a worker's working directory is not the driver's
    root = (Path(cfg.root) if cfg.root else default_root(cfg)).resolve()
    specs = [RunSpec(t, m, s, str(runs.run_dir(t, m, s, root))) for t in tasks for m in cfg.methods for s in cfg.seeds]
    return root, specs


class _RunLog(io.TextIOBase):
    """``<run_dir>/sweep.log`` as a text stream that survives the start of a fresh run.

    ``train(force=True)`` empties a fresh run's folder (one without results) and then writes a new config.json, so
    what is written before that is held here and appended to the file once a config.json
    other than the one found at the start exists (or at close).
    """

    def __init__(self, path: Path, ready: bool) -> None:
        self.path, self._held, self._file = path, [], None
        self._stale = self._config()
        if ready:
            self._open()

    def _config(self) -> tuple[int, int] | None:
        """config.json's inode and mtime (it is written by rename: a new one has a new inode)."""
        try:
            st = (self.path.parent / runs.CONFIG).stat()
        except FileNotFoundError:
            return None
        return st.st_ino, st.st_mtime_ns

    def _open(self) -> None:
        self._file = self.path.open("a")
        self._file.write("".join(self._held))
        self._file.flush()
        self._held.clear()

    def writable(self) -> bool:
        return True

    def check(self, _step: int = 0) -> None:
        """Start writing the file once the run's new config.json exists (train's callback)."""
        if self._file is None and self._config() not in (None, self._stale):
            self._open()

    def write(self, text: str) -> int:
        self.check()
        if self._file is None:
            self._held.append(text)
        else:
            self._file.write(text)
            self._file.flush()
        return len(text)

    def close(self) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._open()
        self._file.close()
        super().close()


def _where() -> str:
    """This process's Ray node and pid, for sweep.log ("node 10.0.0.2 (1a2b3c4d5e6f), pid 123")."""
    import os

    try:
        import ray

        ctx = ray.get_runtime_context()
        return f"node {ray.util.get_node_ip_address()} ({ctx.get_node_id()[:12]}), pid {os.getpid()}"
    except Exception:  # not in a Ray worker
        return f"pid {os.getpid()}"


def train_one(cfg_dict: dict[str, Any], run_dir: str, stop_file: str | None = None,
              deadline: float | None = None) -> dict[str, Any]:
    """Body of one Ray task: train (or resume) one run, logging to ``<run_dir>/sweep.log``.

    Each attempt logs the node it runs on and where it starts from. The run stops gracefully
    (a snapshot, state ``stopped``) when ``stop_file`` appears (the driver was signalled) or
    before ``deadline`` (``time.time()``: the sweep's time limit).
    """
    import contextlib
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from .config import TrainConfig
    from .train import train

    cfg = TrainConfig(**cfg_dict)
    path = Path(run_dir)
    resume = (path / runs.SNAPSHOT).is_file()
    # results without a snapshot are never replaced: train refuses the folder, reported as failed
    force = not resume and not runs.has_results(path)
    path.mkdir(parents=True, exist_ok=True)
    log = _RunLog(path / "sweep.log", ready=resume)
    with log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        start = (f"resuming from its snapshot (eval.csv at env step {runs.status(path, cfg.steps).step})"
                 if resume else "from the start")
        print(f"sweep: {_where()}, {start}", flush=True)
        try:
            stop = StopRequest(stop_file=stop_file, deadline=deadline)
            result = train(cfg, path, resume=resume, force=force, callback=log.check, stop=stop)
            if result.stopped:
                print(f"sweep: stopped at env step {result.env_step} ({result.stopped})", flush=True)
                return {"state": "stopped", "error": "", "log": str(log.path)}
            return {"state": "done", "error": "", "log": str(log.path)}
        except Exception as exc:  # reported; the other runs go on
            traceback.print_exc(file=log)
            return {"state": "failed", "error": f"{type(exc).__name__}: {exc}", "log": str(log.path)}


def _probe(path: str, token: str) -> str:
    """Body of the probe task: write ``token`` at ``path`` on whatever node runs it."""
    import socket

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(token)
    return socket.gethostname()


def check_shared_root(ray, root: Path, timeout_s: float = 600.0) -> int:
    """Make sure every Ray node writes run folders where the driver reads them.

    A probe task pinned to each alive node writes a file under ``root``; the driver must then
    read every one. A node whose file the driver cannot see has ``root`` on storage of its own.

    The probe waits for each node to start a worker (which the runs then reuse): on a busy
    machine that is minutes, hence the long ``timeout_s``.

    Returns:
        the number of nodes checked.

    Raises:
        UsageError: naming the root and a node that does not share it, or a node that did not
            run its probe within ``timeout_s``.
    """
    import uuid

    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    token = uuid.uuid4().hex
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    probe = ray.remote(num_cpus=0, max_retries=0)(_probe)
    paths = {n["NodeID"]: root / f".probe-{n['NodeID'][:16]}" for n in nodes}
    refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
            .remote(str(paths[n["NodeID"]]), token) for n in nodes]
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
    late = [n for n, ref in zip(nodes, refs) if ref not in ready]
    if late:
        raise UsageError(f"sweep root check: {len(late)} of {len(nodes)} Ray nodes (e.g. "
                         f"{late[0].get('NodeManagerAddress', late[0]['NodeID'])}) ran no probe task within "
                         f"{timeout_s:.0f} s; see `ray status` for nodes that are down or overloaded")
    ray.get(refs)
    unseen = [n for n in nodes if not paths[n["NodeID"]].is_file() or paths[n["NodeID"]].read_text() != token]
    for path in paths.values():
        path.unlink(missing_ok=True)
    if unseen:
        node = unseen[0]
        raise UsageError(f"sweep root {root} is not shared: {len(unseen)} of {len(nodes)} Ray nodes (e.g. "
                         f"{node.get('NodeManagerAddress', node['NodeID'])}) write there where this machine "
                         "cannot read; give --root on storage every node mounts at the same path")
    return len(nodes)


def _write_sweep_json(root: Path, cfg: SweepConfig, specs: list[RunSpec]) -> None:
    atomic_write_text(root / "sweep.json", json.dumps(
        {"grid": asdict(cfg), "runs": [asdict(s) for s in specs]}, indent=2, default=str) + "\n")


def _refresh(spec: RunSpec, steps: int) -> runs.RunStatus:
    st = runs.status(Path(spec.run_dir), steps)
    spec.step, spec.last_eval = st.step, st.last_eval
    return st


def run_sweep(cfg: SweepConfig, on_update: Callable[[list[RunSpec]], None] | None = None,
              poll_s: float = 2.0, task_fn: Callable[[dict, str], dict] = train_one) -> tuple[Path, list[RunSpec]]:
    """Run the grid on Ray (local, or the cluster at ``cfg.address``) and return each run's state.

    A run whose Ray node is lost (Ray's NodeDiedError) is resubmitted, up to ``cfg.node_retries``
    times, and resumes from its last snapshot on a node that is left. A run whose worker
    process dies on a live node is reported failed with Ray's reason (it is not retried: run the
    sweep again to resume it); the other runs go on. ``task_fn`` is the body of each Ray task
    (``train_one``; tests pass their own).

    Raises:
        UsageError: bad grid options.
    """
    import ray

    stop = StopRequest(parse_duration(cfg.time_limit) if cfg.time_limit else None)
    stop.check_limit()
    root, specs = plan(cfg)
    root.mkdir(parents=True, exist_ok=True)
    configs = {}
    for spec in specs:
        tc = make_config(cfg.preset, task=spec.task, method=spec.method, seed=spec.seed, steps=cfg.steps,
                         progress=False, **cfg.overrides)
        configs[spec.run_dir] = tc
        st = _refresh(spec, tc.steps)
        if st.state in ("done", "kept"):
            spec.state = "skipped"
        if st.state == "kept":  # a run with results and no snapshot: continuing it would not be exact
            spec.error = (f"kept: results to env step {st.step} and no {runs.SNAPSHOT} to continue them "
                          f"from; move the folder away to train it anew")
    _write_sweep_json(root, cfg, specs)
    todo = [s for s in specs if s.state == "pending"]
    if todo:
        if not ray.is_initialized():
            if cfg.address:
                ray.init(address=cfg.address, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address="local", include_dashboard=False, log_to_driver=False)  # never a running cluster
        check_shared_root(ray, root)
        remote = ray.remote(num_cpus=cfg.cpus_per_run, num_gpus=cfg.gpus_per_run, max_retries=0)(task_fn)
        limit = cfg.max_concurrent or len(todo)
        waiting, running = list(todo), {}
        stop_file = root / f".stop-{uuid.uuid4().hex[:12]}"  # this sweep's own: a stale one stops nothing
        with stop:
            while waiting or running:
                if stop.due() and not stop_file.exists():
                    stop_file.touch()  # the running runs snapshot and stop; the waiting ones stay pending
                while waiting and len(running) < limit and not stop.due():
                    spec = waiting.pop(0)
                    spec.state = "running"
                    running[remote.remote(configs[spec.run_dir].to_dict(), spec.run_dir, str(stop_file),
                                          stop.deadline)] = spec
                if stop.due() and not running:
                    break
                _wait_round(ray, running, waiting, specs, todo, configs, cfg, root, on_update, poll_s)
        stop_file.unlink(missing_ok=True)
    elif on_update is not None:
        on_update(specs)
    _write_sweep_json(root, cfg, specs)
    return root, specs


def _wait_round(ray, running: dict, waiting: list[RunSpec], specs: list[RunSpec], todo: list[RunSpec],
                configs: dict, cfg: SweepConfig, root: Path, on_update: Callable[[list[RunSpec]], None] | None,
                poll_s: float) -> None:
    """Wait up to ``poll_s`` for a run to finish, settle what finished, refresh the table."""
    done, _ = ray.wait(list(running), num_returns=1, timeout=poll_s)
    for ref in done:
        spec = running.pop(ref)
        if _settle(spec, _result(ray, ref, spec), cfg.node_retries):
            waiting.insert(0, spec)  # ahead of runs not yet started: it has work to keep
    for spec in specs:
        if spec.state == "running" or spec in todo:
            _refresh(spec, configs[spec.run_dir].steps)
    _write_sweep_json(root, cfg, specs)
    if on_update is not None:
        on_update(specs)


def _settle(spec: RunSpec, out: dict[str, Any], retries: int) -> bool:
    """Record what a finished task returned; True when the run is to be submitted again."""
    lost = out.pop("lost_node", None)
    if lost is not None:
        spec.lost_nodes.append(f"{lost} at env step {spec.step}")
        if len(spec.lost_nodes) <= retries:
            spec.state, spec.error = "pending", ""
            return True
        out = {**out, "state": "failed", "error": f"its Ray node was lost {len(spec.lost_nodes)} times "
                                                  f"(--node-retries {retries}); last: {lost}"}
    spec.state, spec.error, spec.log = out["state"], out["error"], out["log"]
    return False


def _result(ray, ref, spec: RunSpec) -> dict[str, Any]:
    """What a finished task returned; a task whose worker died (OOM, segfault, os._exit) is a
    failed run with the exit reason Ray gives, and the sweep goes on; one whose node died
    carries ``lost_node`` ("node <ip> (<id>)")."""
    log = str(Path(spec.run_dir) / "sweep.log")
    try:
        return ray.get(ref)
    except ray.exceptions.NodeDiedError as exc:
        text = str(exc)
        ip = text.split("Node IP: ", 1)[1].split(",", 1)[0] if "Node IP: " in text else "?"
        node = text.split("node ID: ", 1)[1][:12] if "node ID: " in text else "?"
        return {"state": "failed", "error": "", "log": log, "lost_node": f"node {ip} ({node})"}
    except Exception as exc:  # ray.exceptions.WorkerCrashedError, RayTaskError, ...
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return {"state": "failed", "error": f"worker died: {type(exc).__name__}: {reason[:300]}", "log": log}


def status_table(specs: list[RunSpec]):
    """A rich Table of the runs: task, method, seed, state, step, last eval, lost nodes."""
    from rich.table import Table

    t = Table(title="sweep")
    for col in ("task", "method", "seed", "state", "env step", "last eval", "nodes lost"):
        t.add_column(col)
    colors = {"done": "green", "skipped": "cyan", "failed": "red", "running": "yellow", "pending": "white",
              "stopped": "magenta"}
    for s in specs:
        t.add_row(s.task, s.method, str(s.seed), f"[{colors[s.state]}]{s.state}[/]", str(s.step),
                  "-" if s.last_eval is None else f"{s.last_eval:.1f}", str(len(s.lost_nodes)))
    return t


def summarize(specs: list[RunSpec]) -> str:
    """One line of counts, one line per failed run with its error and log, one per run skipped
    for a reason (results it keeps), and one per run that was resubmitted after a lost node."""
    counts = {st: sum(s.state == st for s in specs) for st in STATES}
    lines = [", ".join(f"{n} {st}" for st, n in counts.items() if n)]
    lines += [f"failed: {s.run_dir}: {s.error} (log: {s.log})" for s in specs if s.state == "failed"]
    lines += [f"skipped: {s.run_dir}: {s.error}" for s in specs if s.state == "skipped" and s.error]
    lines += [f"resubmitted after a lost node: {s.run_dir}: {'; '.join(s.lost_nodes)} (resumed from its last "
              f"snapshot)" for s in specs if s.lost_nodes and s.state != "failed"]
    return "\n".join(lines)
