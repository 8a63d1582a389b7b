"""`cody transfer`: the encoder stays frozen, the heads learn, bad pairs are refused."""

from __future__ import annotations

import copy
import csv
import json
from pathlib import Path

import pytest
import torch
from PIL import Image
from typer.testing import CliRunner

from cody_tools.train import Trainer
from cody_cli.main import app
from cody_tools.checkpoints import load_policy, load_snapshot
from cody_tools.errors import UsageError
from cody_tools.runs import trained_or_shipped_encoder as default_checkpoint
from cody_tools.transfer import TransferConfig, baseline_method, check_pair, run_transfer
from helpers import one_line_error

TINY = dict(episode_length=80, init_steps=40, eval_every=80, eval_episodes=1, batch_size=8,
            replay_capacity=1000, hidden_dim=32, tensorboard=False)
runner = CliRunner()


@pytest.fixture
def initial_weights(monkeypatch):
    """Record each run's actor and critic weights when training starts."""
    seen = []
    original = Trainer.run

    def spy(self, *args, **kwargs):
        seen.append({"actor": copy.deepcopy(self.agent.actor.state_dict()),
                     "critic": copy.deepcopy(self.agent.critic.state_dict())})
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Trainer, "run", spy)
    return seen


def transfer(smoke_run, tmp_path, **kw):
    cfg = TransferConfig(src="cartpole-swingup", dst="cartpole-balance", ckpt=str(smoke_run / "encoder.pt"),
                         steps=160, run_dir=str(tmp_path / "t"), progress=False, overrides=TINY, **kw)
    return run_transfer(cfg)


def differs(a: dict, b: dict) -> bool:
    return any(not torch.equal(a[k], b[k]) for k in a)


def test_frozen_encoder_is_bit_identical_and_heads_learn(smoke_run, tmp_path, initial_weights):
    res = transfer(smoke_run, tmp_path)
    source = torch.load(smoke_run / "encoder.pt", weights_only=True)["encoder"]
    run = res.run_dir / "seed1" / "transfer"
    trained = torch.load(run / "encoder.pt", weights_only=True)["encoder"]
    assert source.keys() == trained.keys()
    assert all(torch.equal(source[k], trained[k]) for k in source)
    # the snapshot's target encoder is the frozen encoder too
    snap = load_snapshot(run / "snapshot.pt")["agent"]["modules"]
    assert all(torch.equal(source[k], snap["encoder_target"][k]) for k in source)
    policy = load_policy(run / "policy.pt")
    assert differs(initial_weights[0]["actor"], policy.actor.state_dict())
    assert differs(initial_weights[0]["critic"], snap["critic"])
    # the baseline trained its own encoder from scratch, as the paper's vanilla Pixel SAC
    base = torch.load(res.run_dir / "seed1" / "baseline" / "encoder.pt", weights_only=True)["encoder"]
    assert any(not torch.equal(source[k], base[k]) for k in source)
    assert json.loads((res.run_dir / "seed1" / "baseline" / "config.json").read_text())["method"] == "pixel-sac"
    assert "scratch pixel-sac" in res.summary


def test_rad_baseline_is_named_in_table_and_legend(smoke_run, tmp_path):
    res = transfer(smoke_run, tmp_path, baseline="rad")
    assert json.loads((res.run_dir / "seed1" / "baseline" / "config.json").read_text())["method"] == "rad"
    assert "scratch rad" in res.summary
    assert baseline_method(res.run_dir) == "rad"


def test_finetune_changes_the_encoder(smoke_run, tmp_path):
    res = transfer(smoke_run, tmp_path, finetune=True, baseline=None)
    source = torch.load(smoke_run / "encoder.pt", weights_only=True)["encoder"]
    tuned = torch.load(res.run_dir / "seed1" / "transfer" / "encoder.pt", weights_only=True)["encoder"]
    assert any(not torch.equal(source[k], tuned[k]) for k in source)
    assert res.baseline_eval is None


def test_plot_and_summary_match_eval_csv(smoke_run, tmp_path):
    res = transfer(smoke_run, tmp_path)
    with Image.open(res.plot) as im:
        im.verify()
    assert res.plot.name == "transfer.png"
    for agent, table in (("transfer", res.transfer_eval), ("baseline", res.baseline_eval)):
        with (res.run_dir / "seed1" / agent / "eval.csv").open() as f:
            rows = list(csv.DictReader(f))
        assert [float(r["return_mean"]) for r in rows] == [t["return_mean"] for t in table]
        assert f"{table[-1]['return_mean']:.1f}" in res.summary
        assert f"{table[len(table) // 2]['return_mean']:.1f}" in res.summary


def test_bad_pairs_are_one_line_errors(smoke_run, state_run, tmp_path):
    ck = str(smoke_run / "encoder.pt")
    one_line_error(runner.invoke(app, ["transfer", "--src", "cartpole-swingup", "--dst", "walker-rn", "--ckpt", ck]),
                   "walker-rn", "walker-run")
    one_line_error(runner.invoke(app, ["transfer", "--src", "cartpole-swingup", "--dst", "walker-run", "--ckpt", ck]),
                   "crosses domains", "--allow-cross-domain")
    one_line_error(runner.invoke(app, ["transfer", "--src", "cartpole-balance", "--dst", "cartpole-swingup",
                                       "--ckpt", ck]), "cartpole-swingup", "not on --src cartpole-balance")
    one_line_error(runner.invoke(app, ["transfer", "--src", "cartpole-swingup", "--dst", "cartpole-balance",
                                       "--ckpt", str(state_run / "encoder.pt")]), "state-sac", "no pixel encoder")
    one_line_error(runner.invoke(app, ["transfer", "--src", "cartpole-swingup", "--dst", "cartpole-balance",
                                       "--ckpt", ck, "--baseline", "sac"]), "--baseline must be one of pixel-sac, rad, none, got 'sac'", "pixel-sac, rad, none")


def test_cli_training_options_reach_both_agents_and_are_recorded(smoke_run, tmp_path):
    out = tmp_path / "t"
    args = ["transfer", "--src", "cartpole-swingup", "--dst", "cartpole-balance", "--ckpt", str(smoke_run),
            "--steps", "80", "--run-dir", str(out), "--no-progress", "--episode-length", "80",
            "--init-steps", "40", "--eval-every", "80", "--eval-episodes", "1", "--batch-size", "8",
            "--replay-capacity", "1000", "--hidden-dim", "32", "--no-tensorboard", "--critic-lr", "0.0005"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    for arm in ("transfer", "baseline"):
        cfg = json.loads((out / "seed1" / arm / "config.json").read_text())
        assert (cfg["critic_lr"], cfg["batch_size"], cfg["hidden_dim"]) == (0.0005, 8, 32), arm
    info = json.loads((out / "seed1" / "transfer.json").read_text())
    recorded = info["transfer"]["overrides"]
    assert recorded["critic_lr"] == 0.0005 and "latent_dim" not in recorded
    assert (info["source_task"], info["source_method"], info["mode"]) == ("cartpole-swingup", "cody", "frozen")
    # a second seed records its own options beside the first's, which stay as they were
    assert "pipeline check" not in result.output
    second = runner.invoke(app, args + ["--seed", "2", "--critic-lr", "0.0002", "--preset", "smoke"])
    assert second.exit_code == 0 and "smoke preset: a pipeline check" in second.output
    assert json.loads((out / "seed1" / "transfer.json").read_text()) == info
    assert json.loads((out / "seed2" / "transfer.json").read_text())["transfer"]["seed"] == 2
    assert not (out / "config.json").exists()
    one_line_error(runner.invoke(app, args[:7] + ["--aug-pad=-1"]), "--aug-pad must be from 0 to 32, got -1")
    one_line_error(runner.invoke(app, args[:7] + ["--preset", "fast"]), "--preset must be one of paper, smoke, cpu, got 'fast'")


def test_missing_default_checkpoint_prints_train_command(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError, match="cody train --task walker-walk --method cody --seed 3$"):
        check_pair(TransferConfig(src="walker-walk", dst="walker-run", seed=3))
    # where a source ships for another method, the error names it too
    shipped = Path("checkpoints/cartpole-balance-cody/encoder.pt")
    shipped.parent.mkdir(parents=True)
    shipped.write_bytes(b"")
    with pytest.raises(UsageError) as err:
        check_pair(TransferConfig(src="cartpole-balance", dst="cartpole-swingup", method="curl"))
    assert "cody train --task cartpole-balance --method curl --seed 1" in str(err.value)
    assert f"shipped for cartpole-balance: --method cody ({shipped})" in str(err.value)


def test_existing_transfer_folder_is_not_overwritten(smoke_run, tmp_path):
    transfer(smoke_run, tmp_path, baseline=None)
    with pytest.raises(UsageError, match="already exists"):
        transfer(smoke_run, tmp_path, baseline=None)


def test_default_checkpoint_prefers_a_trained_run_then_the_shipped_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    trained = Path("checkpoints/cartpole-balance-cody-seed1/encoder.pt")
    shipped = Path("checkpoints/cartpole-balance-cody/encoder.pt")
    assert default_checkpoint("cartpole-balance", "cody", 1) == trained  # neither: the train command's
    shipped.parent.mkdir(parents=True)
    shipped.write_bytes(b"")
    assert default_checkpoint("cartpole-balance", "cody", 1) == shipped
    trained.parent.mkdir(parents=True)
    trained.write_bytes(b"")
    assert default_checkpoint("cartpole-balance", "cody", 1) == trained
    assert default_checkpoint("cartpole-balance", "cody", 2) == shipped
