"""Progress output: plain lines where the output is not a terminal (logs, nohup, Slurm)."""

from __future__ import annotations

import io

import pytest

from cody_tools.progress import StepProgress


def test_plain_lines_on_a_log_file_each_eval_and_at_the_end():
    log = io.StringIO()
    with StepProgress(1000, description="cartpole-balance cody", stream=log, log_every_s=3600) as bar:
        bar.update(100)                     # no eval, long interval: nothing yet
        bar.update(200, eval_return=321.5)  # a new eval return: one line
        bar.update(300, eval_return=321.5)  # the same return again: no line
        bar.update(1000)
    lines = log.getvalue().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("cartpole-balance cody: 200/1000, ") and "eval 321.5" in lines[0]
    assert "left " in lines[0]
    assert lines[1].startswith("cartpole-balance cody: 1000/1000, ") and "left" not in lines[1]


def test_plain_lines_every_interval_without_evals():
    log = io.StringIO()
    with StepProgress(10, description="rollouts", stream=log, log_every_s=0.0, training=False) as bar:
        for i in range(1, 4):
            bar.update(i)
    lines = log.getvalue().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["rollouts: 1/10", "rollouts: 2/10", "rollouts: 3/10"]
    assert "steps/s" not in lines[0]


def test_the_work_can_correct_the_total():
    log = io.StringIO()
    with StepProgress(10, description="fits", stream=log, log_every_s=0.0, training=False) as bar:
        bar.update(1)
        bar.update(2, total=4)     # the work knows its size better than the caller's guess
        bar.update(4, total=4)
    assert [ln.split(",")[0] for ln in log.getvalue().splitlines()] == ["fits: 1/10", "fits: 2/4", "fits: 4/4"]


def test_disabled_or_failed_jobs_print_nothing_more():
    log = io.StringIO()
    with StepProgress(10, stream=log, enabled=False) as bar:
        bar.update(5, eval_return=1.0)
    assert log.getvalue() == ""
    with pytest.raises(RuntimeError):
        with StepProgress(10, stream=log, log_every_s=3600) as bar:
            bar.update(5)
            raise RuntimeError("boom")
    assert log.getvalue() == ""  # no misleading final line after an exception


def test_no_rate_before_two_percent_of_the_job():
    log = io.StringIO()
    with StepProgress(1000, stream=log, log_every_s=3600) as bar:
        bar.update(8, eval_return=5.0)     # just after the first evaluation
        bar.update(1000, eval_return=9.0)  # the last evaluation: no second line at exit
    lines = log.getvalue().splitlines()
    assert len(lines) == 2, lines
    assert "- steps/s" in lines[0] and "left" not in lines[0]
    assert "eval 9.0" in lines[1] and "- steps/s" not in lines[1]
