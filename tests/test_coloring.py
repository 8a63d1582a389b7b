"""State colourings: names from each domain's MuJoCo model, values from the rollouts' physics state."""

from __future__ import annotations

import re

import numpy as np
import pytest
from typer.testing import CliRunner

from cody_cli.main import app
from cody_tools.analysis.coloring import (COLORINGS, DOMAIN_JOINTS, MODEL_JOINT_NAMES, canonical_coloring,
                                          check_coloring, color_label, color_values, colorings_for)
from cody_tools.analysis.rollouts import collect
from cody_tools.envs import TASKS
from cody_tools.errors import UsageError
from cody_tools.viewer import CheckpointView, ViewerState
from helpers import one_line_error

runner = CliRunner()


@pytest.mark.parametrize("domain", sorted({t.domain for t in TASKS.values()}))
def test_state_names_follow_the_mujoco_model(domain):
    from dm_control import suite

    task = next(t.task for t in TASKS.values() if t.domain == domain)
    model = suite.load(domain, task).physics.model
    kinds = {2: "slide", 3: "hinge"}
    joints = [(model.id2name(j, "joint"), kinds[int(model.jnt_type[j])]) for j in range(model.njnt)]
    # every joint has one position and one velocity, in joint order
    assert [int(model.jnt_qposadr[j]) for j in range(model.njnt)] == list(range(model.nq))
    assert [int(model.jnt_dofadr[j]) for j in range(model.njnt)] == list(range(model.nv))
    aliases = MODEL_JOINT_NAMES.get(domain, {})
    assert [(aliases.get(name, name), kind) for name, kind in DOMAIN_JOINTS[domain]] == joints


def test_cartpole_names_and_values(smoke_run):
    names = colorings_for("cartpole-swingup")
    assert names[:len(COLORINGS)] == list(COLORINGS)
    assert names[len(COLORINGS):] == ["cart position", "cart velocity", "pole angle", "pole angular velocity"]
    ro = collect(smoke_run, episodes=2, seed=1, policy="random", show_progress=False)
    plain = {"cart position": ro.qpos[:, 0], "cart velocity": ro.qvel[:, 0], "pole angle": ro.qpos[:, 1],
             "pole angular velocity": ro.qvel[:, 1], "qpos[1]": ro.qpos[:, 1], "qvel[0]": ro.qvel[:, 0]}
    for name, values in plain.items():
        np.testing.assert_array_equal(color_values(ro, name, "cartpole-swingup"), values)
    assert canonical_coloring("qpos[1]", "cartpole-swingup") == "pole angle"
    assert color_label("qpos[1]", "cartpole-swingup") == "pole angle (qpos[1])"
    assert "right_knee angle" in colorings_for("walker-walk")


def test_a_colouring_the_task_lacks_names_the_valid_ones():
    check_coloring("right_knee angle")  # some task has it: fine before the task is known
    with pytest.raises(UsageError) as err:
        check_coloring("right_knee angle", "cartpole-balance")
    msg = str(err.value)
    assert "cartpole-balance has no colouring 'right_knee angle'" in msg
    assert "pole angle" in msg and "qpos[0..1]" in msg and "left_hip" not in msg
    with pytest.raises(UsageError, match=r"qvel\[0\.\.1\]"):
        check_coloring("qvel[2]", "cartpole-balance")
    with pytest.raises(UsageError, match="cart position"):
        check_coloring("speed")


def test_browser_offers_the_state_colourings(smoke_run):
    ro = collect(smoke_run, episodes=2, seed=1, policy="random", show_progress=False)
    st = ViewerState(ro, [CheckpointView("a", ro.latents, ro.latents[:, :3])], task="cartpole-swingup")
    assert "pole angle" in st.colorings
    st.set_coloring("qpos[1]")
    assert st.coloring == "pole angle" and st.coloring_label == "pole angle (qpos[1])"
    np.testing.assert_array_equal(st.point_values(), ro.qpos[:, 1])
    with pytest.raises(UsageError, match="cartpole-swingup has no colouring"):
        st.set_coloring("rooty angle")


def test_tsne_colours_by_a_state_variable(smoke_run, tmp_path):
    help_text = re.sub(r"[\s│]+", " ", runner.invoke(app, ["tsne", "--help"]).output)  # rich wraps it
    assert "--color-by" in help_text and "pole angular velocity" in help_text and "right_knee" in help_text
    args = ["tsne", str(smoke_run), "--episodes", "2", "--points", "16", "--grid", "4x4", "--perplexity", "5",
            "--policy", "random"]
    result = runner.invoke(app, args + ["--color-by", "pole angle", "--out", str(tmp_path / "a")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "a" / "tsne_scatter.png").is_file()
    one_line_error(runner.invoke(app, args + ["--color-by", "right_hip angle", "--out", str(tmp_path / "b")]),
                   "cartpole-swingup has no colouring 'right_hip angle'", "pole angle")
    one_line_error(runner.invoke(app, args + ["--color-by", "hue"]), "unknown colouring 'hue' (--color-by)")


def test_a_domain_missing_from_the_table_is_read_from_its_model(monkeypatch):
    from dm_control import suite

    from cody_tools.analysis import coloring
    from cody_tools.envs import joints_of, model_joints
    from cody_tools.errors import UsageError

    monkeypatch.delitem(coloring.DOMAIN_JOINTS, "reacher")
    assert coloring.domain_joints("reacher") == model_joints("reacher") == (("shoulder", "hinge"), ("wrist", "hinge"))
    assert "shoulder angle" in coloring.colorings_for("reacher-easy")
    # a model with a free joint (a quaternion in qpos) has no per-joint feature: refused in one line
    with pytest.raises(UsageError, match="joint 'root' is a free joint") as err:
        joints_of(suite.load("humanoid", "stand").physics.model, "humanoid")
    assert "\n" not in str(err.value)
