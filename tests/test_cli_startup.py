"""What `cody` loads before it answers, and what its list of commands says.

``cody --help``, ``cody <command> --help`` and a mistyped option answer in well under a second
because the command line imports only the options of each command (torch-free modules) and each
command imports its work when it runs (docs/performance.md has the times).
"""

from __future__ import annotations

import inspect
import json
import subprocess
import sys

import typer
from typer.testing import CliRunner

from cody_cli import main as cli_main

# what the command line must not import before a command runs: each costs from a tenth of a
# second (numpy) to seconds (torch) of the start
HEAVY = ("torch", "scipy", "ray", "viser", "matplotlib", "dm_control", "numpy", "sklearn", "gymnasium", "PIL",
         "mujoco", "imageio")

_PROBE = """
import contextlib, io, json, sys
import typer
from cody_cli import main
typer.main.get_command(main.app)
codes = []
for argv in (["--help"], ["train", "--help"], ["markov", "--help"], ["train", "--no-such-option"]):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        codes.append(main.run(argv))
print(json.dumps({"codes": codes, "modules": sorted(m for m in sys.modules if m.split(".")[0] in HEAVY)}))
"""


def test_the_command_line_starts_without_the_heavy_libraries() -> None:
    code = f"HEAVY = {HEAVY!r}\n{_PROBE}"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen["codes"] == [0, 0, 0, 2], seen
    assert seen["modules"] == [], f"imported before any command ran: {seen['modules']}"


def test_the_package_imports_its_public_names_when_first_used() -> None:
    code = ("import sys, cody_tools; assert 'torch' not in sys.modules; "
            "from cody_tools import TrainConfig, train, METHODS; import cody_tools.train as t; "
            "assert callable(train) and cody_tools.train is train and t is train; "
            "print(sorted(set(cody_tools.__all__) - set(dir(cody_tools))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]"


def _commands() -> dict[str, typer.core.TyperCommand]:
    return dict(typer.main.get_command(cli_main.app).commands)


def test_each_command_is_listed_with_its_first_paragraph_as_one_sentence() -> None:
    for name, command in _commands().items():
        doc = inspect.cleandoc(command.callback.__doc__)
        first = " ".join(doc.split("\n\n")[0].split())
        assert command.short_help == first, name
        assert first.endswith("."), f"{name}: {first!r} is not a sentence"


def test_the_list_shows_each_line_whole() -> None:
    # a terminal wide enough for any of them: each command on one row, its whole sentence
    result = CliRunner().invoke(cli_main.app, ["--help"], env={"COLUMNS": "400"})
    assert result.exit_code == 0, result.output
    rows = {line.strip("│ ").split(" ", 1)[0]: line for line in result.output.splitlines()}
    for name, command in _commands().items():
        assert name in rows, name
        assert command.short_help in rows[name], (name, rows[name])
