"""`cody sweep` on a local Ray and `cody report` on hand-made and swept run folders."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools import train
from cody_tools.config import make_config
from cody_tools.train import resolve_task_settings
from cody_tools.errors import UsageError
from cody_tools.report import make_report
from cody_tools.sweep import SweepConfig, parse_seeds, run_sweep
from helpers import TINY_NETS, Interrupt, interrupt_at, tiny_config

TINY = dict(episode_length=80, init_steps=40, eval_every=160, eval_episodes=1, batch_size=8,
            replay_capacity=1000, tensorboard=False, video_every=0, **TINY_NETS)


def rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def ray_local():
    """A Ray of this test's own. Its workers run at the niceness of everything else: Ray's
    default of 15 leaves them a few percent of a core beside busy processes."""
    import ray

    with pytest.MonkeyPatch.context() as env:
        env.setenv("RAY_worker_niceness", "0")
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            yield
        finally:
            ray.shutdown()


def sweep_cfg(root: Path, seeds: list[int]) -> SweepConfig:
    return SweepConfig(tasks=["cartpole-swingup"], methods=["pixel-sac"], seeds=seeds, steps=320,
                       root=str(root), cpus_per_run=1, overrides=TINY)


@pytest.mark.slow
def test_sweep_resumes_reports_failures_and_skips_what_is_done(ray_local, tmp_path):
    """One grid holds every case, so Ray trains one run's last episode, not six whole runs:
    seed 1's snapshot is corrupt (its resume fails), seed 2 was interrupted before the sweep
    (it finishes from its snapshot), seed 3's worker process dies (no exception, no return)."""
    from cody_tools.sweep import train_one

    def crash_seed3(cfg_dict, run_dir, *stop):  # pickled by value into the worker
        import os

        if cfg_dict["seed"] == 3:
            os._exit(3)
        return train_one(cfg_dict, run_dir, *stop)

    root = tmp_path / "sweep"
    bad = root / "cartpole-swingup-pixel-sac-seed1"
    bad.mkdir(parents=True)
    (bad / "snapshot.pt").write_text("corrupt")
    cfg = make_config("paper", task="cartpole-swingup", method="pixel-sac", seed=1, steps=320, progress=False, **TINY)
    (bad / "config.json").write_text(resolve_task_settings(cfg)[2].to_json())
    partial = root / "cartpole-swingup-pixel-sac-seed2"
    with pytest.raises(Interrupt):
        train(tiny_config("pixel-sac", seed=2, steps=320, eval_every=160, tensorboard=False), partial,
              callback=interrupt_at(240))
    assert json.loads((partial / "config.json").read_text())["steps"] == 320

    _, specs = run_sweep(sweep_cfg(root, seeds=[1, 2, 3]), task_fn=crash_seed3)
    states = {s.seed: s for s in specs}
    assert states[1].state == "failed" and "snapshot.pt" in states[1].error, states[1].error
    assert Path(states[1].log).is_file() and "Traceback" in Path(states[1].log).read_text()
    assert states[2].state == "done", states[2].error
    assert [int(r["step"]) for r in rows(partial / "train.csv")] == [80, 160, 240, 320]
    assert [int(r["step"]) for r in rows(partial / "eval.csv")] == [0, 160, 320]
    assert states[3].state == "failed" and "worker died" in states[3].error, states[3].error
    assert states[3].log.endswith("sweep.log")
    state = json.loads((root / "sweep.json").read_text())
    assert state["grid"]["seeds"] == [1, 2, 3]
    assert [r["state"] for r in state["runs"]] == ["failed", "done", "failed"]

    # a second invocation skips the finished run and tries the failed ones again
    _, again = run_sweep(sweep_cfg(root, seeds=[1, 2, 3]), task_fn=crash_seed3)
    assert [s.state for s in again] == ["failed", "skipped", "failed"]


@pytest.mark.slow
def test_a_signalled_sweep_stops_each_run_and_the_same_call_continues_them(ray_local, tmp_path):
    """SIGTERM to the sweep's own process: each running run snapshots and stops (state stopped),
    and the same call again resumes them from those snapshots."""
    import os
    import signal

    from cody_tools.checkpoints import load_snapshot

    root = tmp_path / "sweep"
    cfg = SweepConfig(tasks=["cartpole-swingup"], methods=["pixel-sac"], seeds=[1, 2], steps=100_000,
                      root=str(root), cpus_per_run=1, overrides=TINY)

    def signal_past(step: int):
        sent = []

        def on_update(specs) -> None:
            if not sent and all(s.step >= step for s in specs):
                sent.append(os.kill(os.getpid(), signal.SIGTERM))
        return on_update

    _, specs = run_sweep(cfg, on_update=signal_past(160), poll_s=0.5)
    assert [s.state for s in specs] == ["stopped", "stopped"]
    first = {s.seed: load_snapshot(Path(s.run_dir) / "snapshot.pt")["env_step"] for s in specs}
    assert all(step >= 160 for step in first.values())
    assert signal.getsignal(signal.SIGTERM) is not None  # the sweep's handler was taken down again
    _, again = run_sweep(cfg, on_update=signal_past(max(first.values()) + 160), poll_s=0.5)
    assert [s.state for s in again] == ["stopped", "stopped"]
    for s in again:
        assert load_snapshot(Path(s.run_dir) / "snapshot.pt")["env_step"] > first[s.seed]
        assert "resuming from its snapshot" in (Path(s.run_dir) / "sweep.log").read_text()
    assert not list(root.glob(".stop-*"))


def test_sweep_cli_refuses_bad_training_options_before_starting(tmp_path):
    from helpers import one_line_error

    base = ["sweep", "--tasks", "cartpole-swingup", "--methods", "cody", "--root", str(tmp_path / "s")]
    one_line_error(CliRunner().invoke(app, base + ["--batch-size=-3"]), "--batch-size must be at least 0")
    one_line_error(CliRunner().invoke(app, base + ["--seeds", "3-1"]), "seeds '3-1'")
    one_line_error(CliRunner().invoke(app, base + ["--encoder-update", "both"]), "--encoder-update must be one of")
    assert not (tmp_path / "s").exists()


def test_sweep_rejects_bad_grids(tmp_path):
    with pytest.raises(UsageError, match="walker-wlak"):
        run_sweep(SweepConfig(tasks=["walker-wlak"], methods=["cody"], seeds=[1], root=str(tmp_path)))
    with pytest.raises(UsageError, match="cdy"):
        run_sweep(SweepConfig(tasks=["walker-walk"], methods=["cdy"], seeds=[1], root=str(tmp_path)))
    assert parse_seeds("1-3,7") == [1, 2, 3, 7]
    for bad in ["", "3-1", "a-b", "1,,x"]:
        with pytest.raises(UsageError):
            parse_seeds(bad)


def write_run(root: Path, task: str, method: str, seed: int, evals: list[tuple[int, float]],
              wall: float = 50.0, folder: Path | None = None, **config) -> Path:
    run = folder or root / f"{task}-{method}-seed{seed}"
    run.mkdir(parents=True)
    config = {"task": task, "method": method, "seed": seed, "encoder_update": "separate", **config}
    (run / "config.json").write_text(json.dumps({k: v for k, v in config.items() if v is not None}))
    with (run / "eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "return_mean", "return_std", "episodes", "wall_time"])
        for step, ret in evals:
            w.writerow([step, ret, 0.0, 10, 0.0])
    with (run / "train.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "episode", "episode_return", "wall_time", "steps_per_s"])
        w.writerow([evals[-1][0], 0, 0.0, wall, 0.0])
    return run


def test_report_means_and_standard_errors(tmp_path):
    root = tmp_path / "runs"
    returns = {1: [100, 400, 800], 2: [120, 500, 900], 3: [80, 450, 850]}
    for seed, vals in returns.items():
        write_run(root, "cartpole-swingup", "cody", seed, list(zip([0, 100_000, 500_000], vals)), wall=40.0 * seed)
    # this seed stopped early: it is left out at 500K, and the row says so
    write_run(root, "cartpole-swingup", "curl", 1, [(0, 50), (100_000, 300), (300_000, 600)])
    write_run(root, "cartpole-swingup", "curl", 2, [(0, 60), (100_000, 320), (500_000, 700)])
    res = make_report(root, [100_000, 500_000], tmp_path / "out")
    table = {(r["method"], int(r["step"])): r for r in rows(res.table_csv)}
    for step, col in ((100_000, 1), (500_000, 2)):
        vals = [returns[s][col] for s in (1, 2, 3)]
        mean = sum(vals) / 3
        se = math.sqrt(sum((v - mean) ** 2 for v in vals) / 2) / math.sqrt(3)
        assert float(table[("cody", step)]["mean"]) == pytest.approx(mean)
        assert float(table[("cody", step)]["se"]) == pytest.approx(se)
        assert table[("cody", step)]["n_seeds"] == "3"
    assert float(table[("curl", 500_000)]["mean"]) == pytest.approx(700)
    assert (table[("curl", 500_000)]["n_seeds"], table[("curl", 500_000)]["n_runs"]) == ("1", "2")
    assert "curl-seed1" in table[("curl", 500_000)]["missing"]
    assert table[("curl", 100_000)]["missing"] == ""
    md = res.table_md.read_text()
    assert "*" in md and "784 +- 18" in md  # the paper's CoDy 100K on cartpole-swingup
    for png in res.curves:
        with Image.open(png) as im:
            im.verify()
    assert [p.name for p in res.curves] == ["curves_cartpole-swingup.png"]
    compute = res.compute_md.read_text()
    # seconds per 1000 env steps: wall / steps * 1000, averaged over the 3 cody seeds
    assert f"{np.mean([40.0 * s / 500_000 * 1000 for s in (1, 2, 3)]):.1f}" in compute
    assert "| 14-56 |" in compute  # the paper's CoDy compute range beside the measured figure


def test_compute_has_a_row_per_device_for_seeds_run_on_two_machines(tmp_path):
    root = tmp_path / "runs"
    evals = [(0, 10), (100_000, 500)]
    for seed, wall, device in ((1, 1000.0, "Xeon"), (2, 3000.0, "Xeon"), (3, 9000.0, "EPYC")):
        run = write_run(root, "cartpole-swingup", "cody", seed, evals, wall=wall)
        (run / "run_info.json").write_text(json.dumps({"device_name": device}))
    res = make_report(root, [100_000], tmp_path / "o")
    assert [r["n_seeds"] for r in rows(res.table_csv)] == ["3"]  # one arm in the table
    compute = [ln.split(" | ") for ln in res.compute_md.read_text().splitlines() if ln.startswith("| cartpole")]
    assert [(c[2], c[3], c[4]) for c in compute] == [("90.0", "1", "EPYC"), ("20.0", "2", "Xeon")]


def test_report_puts_the_papers_sac_ae_beside_a_sac_ae_run(tmp_path):
    root = tmp_path / "runs"
    write_run(root, "cartpole-swingup", "sac-ae", 1, [(0, 50), (100_000, 300), (500_000, 700)])
    res = make_report(root, [100_000, 500_000], tmp_path / "out")
    md = res.table_md.read_text()
    assert "305 +- 17" in md and "748 +- 47" in md  # the paper's SAC-AE column at 100K and 500K
    assert "| 10-38 |" in res.compute_md.read_text()  # its compute range over the six tasks


def test_report_counts_only_seeds_that_reached_the_step(tmp_path):
    root = tmp_path / "runs"
    every = dict(eval_every=5000)
    grid = [(s, s / 100) for s in range(0, 100_001, 5000)]          # 1000 at 100K
    for seed in (1, 2):
        write_run(root, "cartpole-swingup", "cody", seed, [(s, v + seed) for s, v in grid], **every)
    write_run(root, "cartpole-swingup", "cody", 3, [(0, 0), (5000, 2000), (10_000, 3000)], **every)  # still at 10K
    write_run(root, "cartpole-swingup", "cody", 4, grid[:-1], **every)     # one evaluation short of 100K
    for seed in (1, 2):
        write_run(root, "cartpole-swingup", "pixel-sac", seed, [(s, v / 2) for s, v in grid], **every)
    res = make_report(root, [7500, 100_000], tmp_path / "out", paper=False)
    table = {(r["method"], int(r["step"])): r for r in rows(res.table_csv)}
    late = table[("cody", 100_000)]
    assert (late["n_seeds"], late["n_runs"]) == ("2", "4")
    assert float(late["mean"]) == pytest.approx(1001.5) and float(late["iqm"]) == pytest.approx(1001.5)
    assert float(late["last3_mean"]) == pytest.approx(np.mean([950 + s for s in (1, 2)]))  # 90K, 95K, 100K
    assert "cody-seed3" in late["missing"] and "cody-seed4" in late["missing"]
    # 7.5K lies between evaluations 5K apart: every seed's evaluation at 5K counts
    early = table[("cody", 7500)]
    assert early["n_seeds"] == "4" and early["missing"] == ""
    assert float(early["mean"]) == pytest.approx((51 + 52 + 2000 + 50) / 4)
    pairs = {(r["a"], r["b"], int(r["step"])): r for r in rows(res.improvement_csv)}
    pair = pairs[("cody", "pixel-sac", 100_000)]
    assert (pair["n_a"], pair["runs_a"], pair["n_b"], pair["p_a_above_b"]) == ("2", "4", "2", "1.0")
    assert float(pairs[("cody", "pixel-sac", 7500)]["p_a_above_b"]) == 1.0
    md = res.table_md.read_text()
    assert "| cody | none | 100K | 2 of 4 | 1002 +- 0 * |" in md
    assert "| cartpole-swingup | cody | pixel-sac | 100K | 2 of 4, 2 | 1.00 [1.00, 1.00] |" in md
    assert "left out of n, of every value and of P(A > B)" in md


def test_report_pools_seeds_of_different_budgets_and_says_so(tmp_path):
    root = tmp_path / "runs"
    grid = [(0, 10), (50_000, 300), (100_000, 500)]
    write_run(root, "cartpole-swingup", "cody", 1, grid, steps=100_000, eval_every=50_000, amp=False)
    # extended with --resume --steps 200000: its config.json says 200000 now
    write_run(root, "cartpole-swingup", "cody", 2, grid + [(150_000, 600), (200_000, 700)], steps=200_000,
              eval_every=50_000, amp=False)
    # another setting: a row of its own
    write_run(root, "cartpole-swingup", "cody", 3, grid, steps=100_000, eval_every=50_000, amp=True)
    res = make_report(root, [100_000, 200_000], tmp_path / "out", paper=False)
    table = {(r["method"], int(r["step"])): r for r in rows(res.table_csv)}
    assert {m for m, _ in table} == {"cody [amp=false]", "cody [amp=true]"}
    pooled = table[("cody [amp=false]", 100_000)]
    assert pooled["n_seeds"] == "2" and pooled["source"] == "none; budgets 100K and 200K pooled"
    assert table[("cody [amp=false]", 200_000)]["n_seeds"] == "1"
    assert table[("cody [amp=true]", 100_000)]["source"] == "none"
    assert "| cody [amp=false] | none; budgets 100K and 200K pooled | 200K | 1 of 2 | 700 * |" in \
        res.table_md.read_text()


def test_report_labels_what_old_runs_really_trained(tmp_path):
    root = tmp_path / "runs"
    evals = [(0, 10), (100_000, 500)]
    # 0.1 configs have no encoder_update: their pixel-sac shifted its inputs (RAD), cody was joint
    write_run(root, "cartpole-swingup", "pixel-sac", 1, evals, encoder_update=None)
    write_run(root, "cartpole-swingup", "cody", 1, evals, encoder_update=None)
    write_run(root, "cartpole-swingup", "curl", 1, evals, encoder_update="joint")
    write_run(root, "cartpole-swingup", "rad", 2, evals)
    write_run(root, "cartpole-swingup", "non-mv", 1, evals)
    res = make_report(root, [100_000], tmp_path / "out")
    labels = {r["method"]: int(r["n_seeds"]) for r in rows(res.table_csv)}
    assert labels == {"rad": 2, "cody[joint]": 1, "curl[joint]": 1, "non-mv": 1}


def write_transfer_seed(root: Path, seed: int, evals, baseline_evals, src_folder: Path,
                        info: dict | None, freeze: bool = True) -> None:
    seed_dir = root / f"seed{seed}"
    write_run(root, "cartpole-swingup", "pixel-sac", seed, evals, folder=seed_dir / "transfer",
              encoder_init=str(src_folder / "encoder.pt"), freeze_encoder=freeze)
    write_run(root, "cartpole-swingup", "pixel-sac", seed, baseline_evals, folder=seed_dir / "baseline")
    if info is not None:
        (seed_dir / "transfer.json").write_text(json.dumps(info))


def test_report_pools_transfer_seeds_whatever_their_source_folder(tmp_path):
    root = tmp_path / "runs"
    finals = {1: 700.0, 2: 760.0, 3: 610.0}
    # three seeds, each from its own source run: one records its source in transfer.json, one
    # points at a source folder holding config.json, one only at a folder named <task>-<method>-seed<N>
    # and all three name one encoder: folders of the same name (one source run copied to two machines)
    src2 = tmp_path / "elsewhere" / "cartpole-balance-cody-seed3"
    src2.mkdir(parents=True)
    (src2 / "config.json").write_text(json.dumps({"task": "cartpole-balance", "method": "cody",
                                                  "encoder_update": "separate"}))
    sources = {1: tmp_path / "gone1" / "cartpole-balance-cody-seed3", 2: src2,
               3: tmp_path / "gone" / "cartpole-balance-cody-seed3"}
    infos = {1: {"source_task": "cartpole-balance", "source_method": "cody"}, 2: None, 3: None}
    for seed in (1, 2, 3):
        write_transfer_seed(root / "transfer-cartpole", seed, [(0, 100), (100_000, finals[seed])],
                            [(0, 20), (100_000, 200.0 + seed)], sources[seed], infos[seed])
    # a finetuned run is another experiment, and so is a transfer from a joint-update source
    write_transfer_seed(root / "finetuned", 1, [(0, 100), (100_000, 900)], [(0, 20), (100_000, 250)],
                        sources[3], None, freeze=False)
    old_src = tmp_path / "old-source"
    old_src.mkdir()
    (old_src / "config.json").write_text(json.dumps({"task": "cartpole-balance", "method": "cody"}))
    write_transfer_seed(root / "old", 1, [(0, 100), (100_000, 500)], [(0, 20), (100_000, 260)], old_src, None)
    write_run(root, "cartpole-swingup", "pixel-sac", 1, [(0, 10), (100_000, 300)])  # from scratch
    # another CoDy encoder: its seeds compare that encoder, so they get their own row
    write_transfer_seed(root / "other-source", 1, [(0, 100), (100_000, 400)], [(0, 20), (100_000, 270)],
                        tmp_path / "gone" / "cartpole-balance-cody-seed4", None)
    res = make_report(root, [100_000], tmp_path / "out")
    table = {r["method"]: r for r in rows(res.table_csv)}
    seed3 = "transfer[frozen cody from cartpole-balance] [encoder=cartpole-balance-cody-seed3]"
    seed4 = "transfer[frozen cody from cartpole-balance] [encoder=cartpole-balance-cody-seed4]"
    assert table[seed4]["mean"] == "400.0"
    frozen = table[seed3]
    vals = list(finals.values())
    mean = sum(vals) / 3
    assert frozen["n_seeds"] == "3"
    assert float(frozen["mean"]) == pytest.approx(mean)
    assert float(frozen["se"]) == pytest.approx(math.sqrt(sum((v - mean) ** 2 for v in vals) / 2 / 3))
    assert table["transfer[finetuned cody from cartpole-balance]"]["n_seeds"] == "1"
    assert table["transfer[frozen cody[joint] from cartpole-balance]"]["mean"] == "500.0"
    assert float(table["pixel-sac (transfer baseline)"]["mean"]) == pytest.approx((201 + 202 + 203 + 250 + 260 + 270) / 6)
    assert table["pixel-sac"]["mean"] == "300.0"
    assert set(table) == {seed3, seed4, "transfer[finetuned cody from cartpole-balance]",
                          "transfer[frozen cody[joint] from cartpole-balance]", "pixel-sac (transfer baseline)",
                          "pixel-sac"}


def test_report_never_pools_runs_of_different_settings(tmp_path):
    root = tmp_path / "runs"
    cpu = dict(batch_size=64, replay_capacity=100_000, init_steps=1000, eval_every=5000, eval_episodes=5)
    evals = [(0, 10), (100_000, 500)]
    write_run(root, "cartpole-swingup", "cody", 1, evals, aux_lr=0.001, **cpu)
    write_run(root, "cartpole-swingup", "cody", 2, evals, aux_lr=0.001, **cpu)
    write_run(root, "cartpole-swingup", "cody", 3, evals, aux_lr=0.0003, **cpu)
    write_run(root, "cartpole-swingup", "cody", 4, evals, aux_lr=0.001, **{**cpu, "batch_size": 32})
    # pixel-sac has no auxiliary learning rate: its value does not split it; presets do
    write_run(root, "cartpole-swingup", "pixel-sac", 1, evals, aux_lr=0.001, **cpu)
    write_run(root, "cartpole-swingup", "pixel-sac", 2, evals, aux_lr=0.0003, **cpu)
    res = make_report(root, [100_000], tmp_path / "out")
    labels = {r["method"]: int(r["n_seeds"]) for r in rows(res.table_csv)}
    assert labels == {"cody [aux_lr=0.001, preset=cpu]": 2, "cody [aux_lr=0.0003, preset=cpu]": 1,
                      "cody [aux_lr=0.001, preset=custom]": 1, "pixel-sac": 2}
    assert res.table_md.read_text().count("784 +- 18") == 3  # the paper's CoDy row beside each


def test_report_splits_seeds_that_differ_in_any_setting_but_outputs(tmp_path):
    root = tmp_path / "runs"
    evals = [(0, 10), (100_000, 500)]
    write_run(root, "cartpole-swingup", "cody", 1, evals, amp=True, progress=True)
    write_run(root, "cartpole-swingup", "cody", 2, evals, amp=True, progress=False, video_every=-1)
    write_run(root, "cartpole-swingup", "cody", 3, evals, amp=False)
    labels = {r["method"]: int(r["n_seeds"]) for r in rows(make_report(root, [100_000], tmp_path / "o").table_csv)}
    assert labels == {"cody [amp=true]": 2, "cody [amp=false]": 1}


def test_fields_a_config_predates_pool_when_the_run_never_read_them(tmp_path):
    """A CoDy config of before sac-ae lacks the decoder's fields and `augment`: it pools with one
    that has them at values CoDy never reads; for sac-ae, which reads them, they split the arm."""
    from cody_tools.report import pooled_config

    root = tmp_path / "runs"
    evals = [(0, 10), (100_000, 500)]
    decoder = {"decoder_lr": 1e-3, "decoder_latent_lambda": 1e-6, "decoder_weight_lambda": 1e-7}
    write_run(root, "cartpole-swingup", "cody", 1, evals)
    write_run(root, "cartpole-swingup", "cody", 2, evals, augment=False, **decoder)
    write_run(root, "cartpole-swingup", "cody", 3, evals, augment=True)  # read by no cody update, but set
    write_run(root, "cartpole-swingup", "sac-ae", 1, evals, **decoder)
    write_run(root, "cartpole-swingup", "sac-ae", 2, evals, **{**decoder, "decoder_lr": 3e-4})
    labels = {r["method"]: int(r["n_seeds"]) for r in rows(make_report(root, [100_000], tmp_path / "o").table_csv)}
    assert labels == {"cody [augment=false]": 2, "cody [augment=true]": 1,
                      "sac-ae [decoder_lr=0.001]": 1, "sac-ae [decoder_lr=0.0003]": 1}
    # the paper's compute figure stands beside every arm of its method, whatever its label adds
    compute = (tmp_path / "o" / "compute.md").read_text()
    assert compute.count("| 14-56 |") == 2 and compute.count("| 10-38 |") == 2, compute
    # cody reads its own weights, not the decoder's; a frozen transfer's heads read no objective's
    cody = pooled_config({"task": "t", "method": "cody", "tmi_weight": 100.0, **decoder})
    assert "tmi_weight" in cody and not set(decoder) & set(cody)
    frozen = pooled_config({"task": "t", "method": "cody", "tmi_weight": 100.0, "encoder_init": "a/b/encoder.pt", **decoder})
    assert "tmi_weight" not in frozen and not set(decoder) & set(frozen) and frozen["encoder"] == "b"


@pytest.mark.parametrize("folder", ["transfer-cartpole", "transfer-walker", "markov-cartpole"])
def test_shipped_rows_pool_only_seeds_of_one_config(folder):
    from cody_tools.report import config_differences, find_runs

    groups: dict = {}
    for run in find_runs(Path(__file__).resolve().parents[1] / "docs" / "results" / folder):
        groups.setdefault((run.task, run.method), []).append(json.loads((run.path / "config.json").read_text()))
    assert groups
    for key, configs in groups.items():
        assert config_differences(configs) == [], key


@pytest.mark.parametrize("folder, at, curves", [
    ("transfer-cartpole", [50_000, 100_000], ["curves_cartpole-swingup.png"]),
    ("transfer-walker", [15_000, 30_000], ["curves_walker-run.png", "curves_walker-stand.png"]),
])
def test_shipped_transfer_results_remake_their_table(tmp_path, folder, at, curves):
    docs = Path(__file__).resolve().parents[1] / "docs"
    shipped = docs / "results" / folder
    res = make_report(shipped, at, tmp_path / "report")
    for name in ("table.md", "table.csv", "compute.md"):
        assert (tmp_path / "report" / name).read_text() == (shipped / "report" / name).read_text(), name
    assert sorted(p.name for p in res.curves) == curves
    # docs/transfer.md quotes the shipped table between its markers, unedited
    page = (docs / "transfer.md").read_text()
    quoted = page.split(f"<!-- {folder}-table -->\n")[1].split(f"\n<!-- /{folder}-table -->")[0]
    assert quoted == (shipped / "report" / "table.md").read_text().strip()


def test_report_errors_and_cli(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["report", str(tmp_path / "nothing")])
    assert r.exit_code == 2 and "root: no such file or folder" in r.output
    (tmp_path / "empty").mkdir()
    r = runner.invoke(app, ["report", str(tmp_path / "empty")])
    assert r.exit_code == 2 and "no run folders" in r.output
    write_run(tmp_path / "ok", "walker-walk", "cody", 1, [(0, 10), (100_000, 600)])
    r = runner.invoke(app, ["report", str(tmp_path / "ok"), "--at", "100000", "--no-paper"])
    assert r.exit_code == 0, r.output
    # one seed: no standard error, no interval
    assert "| walker-walk | cody | none | 100K | 1 | 600 | 600 (one seed: no interval) | 305 |" in r.output  # last 3: (10 + 600) / 2
    r = runner.invoke(app, ["report", str(tmp_path / "ok"), "--at", "1500,100000"])
    assert r.exit_code == 0 and "| 1500 |" in r.output and "| 100K |" in r.output
    r = runner.invoke(app, ["report", str(tmp_path / "ok"), "--at", "10k"])
    assert r.exit_code == 2 and "--at" in r.output


def plain_iqm(values: list[float]) -> float:
    """The mean of the middle half: rliable's 25% trimmed mean drops floor(n / 4) seeds at each end."""
    x, k = np.sort(values), len(values) // 4
    return float(x[k:len(x) - k].mean())


@pytest.mark.parametrize("values", [[10, 50, 20, 90, 30, 70, 40, 60], [5, 1, 3], [2.0, 4.0], [7, 1, 9, 3, 5]])
def test_iqm_is_the_mean_of_the_middle_half(values):
    from cody_tools.analysis.rl_stats import iqm

    est = iqm(values)
    assert est.value == pytest.approx(plain_iqm(values))
    assert min(values) <= est.low <= est.value <= est.high <= max(values)
    assert iqm([10, 50, 20, 90, 30, 70, 40, 60]).value == pytest.approx(45.0)  # (30 + 40 + 50 + 60) / 4
    one = iqm([42.0])
    assert one.value == 42.0 and one.low is None and one.high is None


def test_probability_of_improvement_known_answers():
    from rliable import metrics
    from cody_tools.analysis.rl_stats import pairwise_improvement, probability_of_improvement

    above = probability_of_improvement([700, 800, 900], [100, 200, 300])
    assert (above.value, above.low, above.high) == (1.0, 1.0, 1.0)
    below = probability_of_improvement([100, 200, 300], [700, 800, 900])
    assert (below.value, below.low, below.high) == (0.0, 0.0, 0.0)
    same = probability_of_improvement([1, 2, 3], [1, 2, 3])
    assert same.value == 0.5 and same.low < 0.5 < same.high
    # 2 of the 4 pairs above, one tie: (2 + 0.5) / 4
    assert probability_of_improvement([3, 5], [2, 5]).value == pytest.approx(0.625)
    one = probability_of_improvement([3, 1], [2])
    assert one.value == 0.5 and one.low is None
    # the bootstrap's statistic is rliable's, ties included
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.integers(0, 5, size=(4, 1)), rng.integers(0, 5, size=(3, 1))
        assert pairwise_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y))


def test_last_three_mean_up_to_the_step():
    from cody_tools.analysis.rl_stats import last_mean

    evals = [(0, 0.0), (5, 10.0), (10, 20.0), (15, 30.0), (20, 100.0)]
    assert last_mean(evals, 15) == pytest.approx(20.0)   # 5, 10 and 15
    assert last_mean(evals, 17) == pytest.approx(20.0)   # the eval at 20 is after the step
    assert last_mean(evals, 5) == pytest.approx(5.0)     # only two evaluations so far
    assert last_mean(evals, -1) is None


def test_report_rows_have_iqm_last_three_source_and_pairs(tmp_path):
    root = tmp_path / "runs"
    finals = {"cody": [500, 600, 700, 800], "pixel-sac": [100, 200, 300, 400]}
    for method, vals in finals.items():
        for seed, v in enumerate(vals, 1):
            write_run(root, "cartpole-swingup", method, seed, [(0, 0), (50, v / 2), (100, v), (150, 3 * v)])
    src = tmp_path / "src"
    src.mkdir()
    (src / "config.json").write_text(json.dumps({"task": "cartpole-balance", "method": "cody", "steps": 12_345,
                                                 "encoder_update": "separate", "amp": False}))
    write_transfer_seed(root / "tr", 1, [(0, 0), (100, 950)], [(0, 0), (100, 50)], src, None)
    res = make_report(root, [100], tmp_path / "out", paper=False)
    table = {r["method"]: r for r in rows(res.table_csv)}
    cody = table["cody"]
    assert float(cody["iqm"]) == pytest.approx(plain_iqm(finals["cody"]))  # 650: the middle two
    assert float(cody["last3_mean"]) == pytest.approx(np.mean([(0 + v / 2 + v) / 3 for v in finals["cody"]]))
    assert cody["source"] == "none" and cody["n_seeds"] == "4"
    assert table["transfer[frozen cody from cartpole-balance]"]["source"] == \
        "12345 env steps of cartpole-balance (cody, float32), frozen"
    md = res.table_md.read_text()
    assert "| 950 | 950 (one seed: no interval) |" in md
    pairs = {(r["a"], r["b"]): r for r in rows(res.improvement_csv)}
    assert float(pairs[("cody", "pixel-sac")]["p_a_above_b"]) == 1.0
    assert pairs[("transfer[frozen cody from cartpole-balance]", "cody")]["low"] == ""  # one seed
    assert "| cartpole-swingup | cody | pixel-sac | 100 | 4, 4 | 1.00 [1.00, 1.00] |" in md


def test_shipped_transfer_sources():
    from cody_tools.report import base_label, find_runs, pooled_source

    docs = Path(__file__).resolve().parents[1] / "docs" / "results"
    ckpt = Path(__file__).resolve().parents[1] / "checkpoints"
    steps = {n: json.loads((ckpt / n / "config.json").read_text())["steps"] // 1000
             for n in ("cartpole-balance-cody", "walker-walk-cody")}
    sources: dict[tuple[str, str, str], list[str]] = {}
    for r in find_runs(docs / "transfer-cartpole") + find_runs(docs / "transfer-walker"):
        sources.setdefault((r.task, base_label(r.method), r.encoder), []).append(r.source)
    # cartpole's cody runs recorded another clone's absolute path; their source.json, written
    # after the run, names the shipped checkpoint by the digest of the file they loaded
    frozen_cody = ("cartpole-swingup", "transfer[frozen cody from cartpole-balance]")
    assert pooled_source(sources[(*frozen_cody, "cartpole-balance-cody")]) == \
        f"{steps['cartpole-balance-cody']}K env steps of cartpole-balance (cody, bfloat16), frozen"
    # the campaign's float32 arms recorded the campaign clone's path; found by digest as well
    for method, encoder in (("cody", "cartpole-balance-cody-fp32"), ("non-pred", "cartpole-balance-non-pred-fp32"),
                            ("sac-ae", "cartpole-balance-sac-ae-fp32"), ("curl", "cartpole-balance-curl-fp32")):
        key = ("cartpole-swingup", f"transfer[frozen {method} from cartpole-balance]", encoder)
        assert pooled_source(sources[key]) == f"100K env steps of cartpole-balance ({method}, float32), frozen"
    assert pooled_source(sources[("walker-run", "transfer[frozen cody from walker-walk]", "walker-walk-cody")]) == \
        f"{steps['walker-walk-cody']}K env steps of walker-walk (cody, bfloat16), frozen"
    assert set(sources[("cartpole-swingup", "pixel-sac", "")]) == {"none"}


def test_a_source_committed_apart_from_its_arm_is_found_by_its_digest(tmp_path):
    """A campaign arm recorded its source's path on the training machine; committed elsewhere, the
    path leads nowhere, and the repository's copy of the source is found by the file's digest."""
    from cody_tools.fileio import file_digest
    from cody_tools.report import find_runs

    shipped = Path(__file__).resolve().parents[1] / "checkpoints" / "cartpole-balance-non-pred"
    gone = tmp_path / "gone" / "cartpole-balance-non-pred-fp32"
    digest = file_digest(shipped / "encoder.pt")
    info = {"source_task": "cartpole-balance", "source_method": "non-pred", "source_digest": digest,
            "source_path": "../../gone-too/cartpole-balance-non-pred-fp32/encoder.pt"}
    write_transfer_seed(tmp_path / "arm", 1, [(0, 0), (100, 500)], [(0, 0), (100, 50)], gone, info)
    arm = tmp_path / "arm" / "seed1" / "transfer"
    (arm / "source.json").write_text(json.dumps({"path": "../../../gone/x/encoder.pt", "digest": digest}))
    run = next(r for r in find_runs(tmp_path / "arm") if r.method.startswith("transfer"))
    assert run.source == "100K env steps of cartpole-balance (non-pred, float32), frozen"
    # another digest finds nothing: never a folder guessed from a name
    (arm / "source.json").write_text(json.dumps({"path": "../../../gone/x/encoder.pt", "digest": "0" * 64}))
    (tmp_path / "arm" / "seed1" / "transfer.json").write_text(json.dumps({**info, "source_digest": "0" * 64}))
    import cody_tools.report_sources as sources
    sources._checkpoints_by_digest.cache_clear()
    run = next(r for r in find_runs(tmp_path / "arm") if r.method.startswith("transfer"))
    assert "env steps unknown" in run.source, run.source


def test_pooled_source_names_each_text_once():
    from cody_tools.report import pooled_source

    assert pooled_source(["100K env steps of a (cody), frozen"] * 2) == "100K env steps of a (cody), frozen"
    assert pooled_source(["none", "none"]) == "none"
    assert pooled_source(["none", "50K env steps of a (rad), frozen"]) == "50K env steps of a (rad), frozen; none"


def test_curves_draw_seeds_below_five_and_bands_from_five(tmp_path):
    from matplotlib.collections import PolyCollection
    from cody_tools.palette import method_color
    from cody_tools.report import curves_figure, draws_seeds, find_runs

    assert draws_seeds(2) and draws_seeds(4) and not draws_seeds(5)
    root = tmp_path / "runs"
    for seed in (1, 2):
        write_run(root, "cartpole-swingup", "pixel-sac", seed, [(0, 20), (100, 22 + seed)])
    for seed in range(1, 6):
        write_run(root, "cartpole-swingup", "cody", seed, [(0, 20), (100, 40 + seed)])
    write_transfer_seed(root / "tr", 1, [(0, 20), (100, 47)], [(0, 20), (100, 30)], root / "x" / "cartpole-balance-cody",
                        None)
    ax = curves_figure(find_runs(root), "cartpole-swingup").axes[0]
    by_label = {line.get_label(): line for line in ax.lines}
    assert by_label["pixel-sac (n=2)"].get_color() == method_color("pixel-sac")
    assert by_label["cody (n=5)"].get_color() == method_color("cody")
    frozen = by_label["transfer[frozen cody from cartpole-balance] (n=1)"]
    assert frozen.get_color() == method_color("cody") and frozen.get_linestyle() == "--"
    thin = [line for line in ax.lines if line.get_label().startswith("_")]
    assert by_label["pixel-sac (transfer baseline) (n=1)"].get_linestyle() == "-"
    # pixel-sac's 2 seeds as thin lines in its colour; cody's 5 seeds as one band; one seed: its line only
    assert len(thin) == 2 and all(line.get_color() == method_color("pixel-sac") for line in thin)
    assert len([c for c in ax.collections if isinstance(c, PolyCollection)]) == 1
    assert "thin lines: seeds" in ax.get_title() and "band: 95% t interval over n seeds" in ax.get_title()
    assert ax.get_ylim()[1] < 100  # fits the data
    assert curves_figure(find_runs(root), "cartpole-swingup", paper_range=True).axes[0].get_ylim() == (0, 1000)


def test_curves_tell_apart_arms_of_one_method_in_two_settings(tmp_path):
    from cody_tools.report import curves_figure, find_runs

    root = tmp_path / "runs"
    write_run(root, "cartpole-swingup", "cody", 1, [(0, 20), (100, 40)], amp=True)
    write_run(root, "cartpole-swingup", "cody", 2, [(0, 20), (100, 60)], amp=False)
    write_run(root, "cartpole-swingup", "pixel-sac", 1, [(0, 20), (100, 30)])
    ax = curves_figure(find_runs(root), "cartpole-swingup").axes[0]
    by_label = {line.get_label(): line for line in ax.lines}
    amp_on, amp_off = by_label["cody [amp=true] (n=1)"], by_label["cody [amp=false] (n=1)"]
    assert amp_on.get_color() == amp_off.get_color() and amp_on.get_linestyle() == amp_off.get_linestyle()
    assert {amp_on.get_marker(), amp_off.get_marker()} == {"o", "s"}
    assert by_label["pixel-sac (n=1)"].get_marker() in ("None", None, "")  # its colour is its own


def test_curves_legend_sits_below_the_axes_and_the_figure_grows_with_it(tmp_path):
    """Long arm labels (a transfer arm's source and settings) must not hide the curves."""
    from cody_tools.report import curves_figure, find_runs

    root = tmp_path / "runs"
    for i, method in enumerate(("cody", "pixel-sac", "rad")):
        write_run(root, "cartpole-swingup", method, 1, [(0, 20), (100, 900 - 100 * i)])
    few = curves_figure(find_runs(root), "cartpole-swingup")
    write_run(root, "cartpole-swingup", "curl", 1, [(0, 20), (100, 950)])
    write_run(root, "cartpole-swingup", "non-pred", 1, [(0, 20), (100, 950)])
    more = curves_figure(find_runs(root), "cartpole-swingup")
    assert more.get_figheight() > few.get_figheight() and more.get_figwidth() == few.get_figwidth()
    renderer = more.canvas.get_renderer()
    ax = more.axes[0]
    legend, axes = ax.get_legend().get_window_extent(renderer), ax.get_window_extent(renderer)
    assert len(ax.get_legend().get_texts()) == 5
    assert legend.y1 < axes.y0 and legend.y0 >= 0   # wholly below the axes, inside the figure


def test_probability_of_improvement_interval_ignores_and_keeps_the_global_rng():
    """rliable's two-arm bootstrap draws from numpy's global RNG: the interval must not depend on
    what ran before (a flaky shipped table did), and the caller's global state must be kept."""
    from cody_tools.analysis.rl_stats import probability_of_improvement

    a, b = [794.0, 718.0, 854.0], [732.0, 628.0, 815.0]
    seen = set()
    for seed in (0, 1, 2, 3):
        np.random.seed(seed)
        est = probability_of_improvement(a, b)
        seen.add((est.low, est.high))
        assert np.random.rand() == np.random.RandomState(seed).rand()  # the caller's stream goes on untouched
    assert len(seen) == 1
