"""`cody bench --json` runs on the CPU and writes every field (no test asserts a time)."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from cody_cli.main import app


def test_bench_json_has_every_field():
    result = CliRunner().invoke(app, ["bench", "--json", "--device", "cpu", "--repeats", "1",
                                      "--warmup", "1", "--batch", "4", "--env-steps", "2",
                                      "--methods", "cody,state-sac"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    for key in ["task", "batch", "device", "device_name", "torch", "threads", "amp", "compile",
                "repeats", "sample_aug_ms", "env_step_ms", "methods"]:
        assert key in data, key
    assert data["device"] == "cpu" and data["batch"] == 4
    assert set(data["methods"]) == {"cody", "state-sac", "pixel-sac"}
    for stats in data["methods"].values():
        for k in ["update_ms_median", "update_ms_p25", "update_ms_p75", "update_ms_min",
                  "update_ms_max", "ratio_to_pixel_sac"]:
            assert stats[k] > 0, k
    assert data["methods"]["pixel-sac"]["ratio_to_pixel_sac"] == 1.0
    assert data["env_step_ms"]["action_repeat"] == 8 and data["env_step_ms"]["ms_median"] > 0
    assert data["sample_aug_ms"]["ms_median"] > 0


def test_bench_rejects_unknown_method():
    result = CliRunner().invoke(app, ["bench", "--methods", "cody,crul"])
    assert result.exit_code == 2
    assert "unknown method 'crul'" in result.output
