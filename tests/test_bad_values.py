"""Every option of every command, given a wrong type, an out-of-range value and an empty value.

The cases come from the config dataclasses (each field's type and declared rule, options.py), so
a new option is walked without touching this file. Each case must exit 2 with one line on stderr
that names the option, before any work starts: the config's ``validate`` is wrapped to stop the
command right after it, and a case that gets there was let through.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Iterator

import pytest

from cli.common import _annotation
from cli.main import app, run
from cody_tools.config import TrainConfig
from cody_tools.options import flag_name

ROOT = Path(__file__).resolve().parents[1]
CODY = str(ROOT / "checkpoints" / "cartpole-balance-cody")
RESULTS = str(ROOT / "docs" / "results" / "transfer-cartpole")

# arguments that reach validation: each command's required options and a valid positional
BASE: dict[str, list[str]] = {
    "train": ["--task", "cartpole-swingup"],
    "transfer": ["--src", "cartpole-balance", "--dst", "cartpole-swingup"],
    "sweep": ["--tasks", "cartpole-swingup", "--methods", "cody", "--seeds", "1"],
    "report": [RESULTS],
    "bench": [],
    "gym": ["cody/cartpole-swingup-v0"],
    "tsne": [CODY], "video": [CODY], "evaluate": [CODY], "markov": [CODY], "browse": [CODY],
}

# text options whose values no rule can judge before the work that uses them: why, per option
FREE_TEXT: dict[tuple[str, str], str] = {
    ("browse", "host"): "any address; the OS judges it when the server binds",
    ("sweep", "address"): "any Ray address (auto, HOST:PORT, ray://HOST:PORT); Ray judges it when joining",
    ("gym", "env_id"): "an id or a task name; checked by the registry in validate",
}


class Reached(Exception):
    """The command got past validation: the bad value was let through."""


@dataclasses.dataclass
class Case:
    command: str
    field: dataclasses.Field
    kind: str  # "type", "range" or "empty"
    value: str

    @property
    def id(self) -> str:
        return f"{self.command}-{self.field.name}-{self.kind}"


def _commands() -> dict[str, Any]:
    return {c.name: c.callback for c in app.registered_commands}


def _fields(callback: Any) -> Iterator[dataclasses.Field]:
    cls = getattr(callback, "config_class", None)
    if cls is None:
        return
    yield from (f for f in dataclasses.fields(cls) if f.metadata.get("cli", True))
    train = {f.name: f for f in dataclasses.fields(TrainConfig)}
    yield from (train[name] for name in getattr(callback, "train_fields", ()))


def _numeric(f: dataclasses.Field) -> bool:
    text = f.type if isinstance(f.type, str) else str(f.type)
    return "int" in text or "float" in text


def _out_of_range(command: str, f: dataclasses.Field) -> str | None:
    m = f.metadata
    if _numeric(f):
        if m.get("above") is not None:
            return str(m["above"])
        if m.get("low") is not None:
            return str(m["low"] - 1)
        if m.get("high") is not None:
            return str(m["high"] + 1)
        if m.get("check"):
            return "-1"
        return "nan" if "float" in str(f.type) else None
    if m.get("choices") or m.get("check"):
        return "no-such-value"
    if m.get("path") == "in":
        return str(ROOT / "no-such-file.pt")
    if m.get("path") == "out":
        return str(ROOT / "README.md" / "out")
    return None


def cases() -> list[Case]:
    out = []
    for command, callback in _commands().items():
        for f in _fields(callback):
            if _annotation(f) is bool or "bool" in str(f.type):
                continue  # a --flag/--no-flag takes no value
            if not f.metadata.get("empty_ok"):
                out.append(Case(command, f, "empty", ""))
            if _numeric(f):
                out.append(Case(command, f, "type", "abc"))
            bad = _out_of_range(command, f)
            if bad is not None:
                out.append(Case(command, f, "range", bad))
    return out


def _argv(case: Case) -> list[str]:
    base = list(BASE.get(case.command, []))
    if case.field.metadata.get("argument"):
        positional = [a for a in base if not a.startswith("-")][:1]
        base = [a for a in base if a not in positional] if positional else base
        return [case.command, case.value, *base]
    return [case.command, *base, flag_name(case.field), case.value]


@pytest.fixture
def stop_after_validation(monkeypatch: pytest.MonkeyPatch) -> None:
    """Wrap every config's validate so that a command stops right after it (no work is done)."""
    for callback in _commands().values():
        cls = getattr(callback, "config_class", None)
        if cls is None or not hasattr(cls, "validate"):
            continue
        original = cls.validate

        def validate(self: Any, _original: Any = original) -> None:
            _original(self)
            raise Reached
        monkeypatch.setattr(cls, "validate", validate)


def _outcome(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int | str, list[str]]:
    try:
        code: int | str = run(argv)
    except Reached:
        code = "reached"
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    return code, lines


ALL = cases()


def test_the_walk_covers_every_command_and_many_cases() -> None:
    walked = {c.command for c in ALL}
    assert walked == set(BASE), f"commands without cases or without a BASE entry: {walked ^ set(BASE)}"
    assert len(ALL) > 200, len(ALL)


@pytest.mark.parametrize("command", sorted(BASE))
def test_the_base_arguments_pass_validation(command: str, stop_after_validation: None,
                                            capsys: pytest.CaptureFixture) -> None:
    # without this, a case could 'fail' for a reason the walk did not give
    code, lines = _outcome([command, *BASE[command]], capsys)
    assert code == "reached", lines


def test_every_value_taking_option_declares_a_rule() -> None:
    unruled = []
    for command, callback in _commands().items():
        for f in _fields(callback):
            if "bool" in str(f.type) or (command, f.name) in FREE_TEXT:
                continue
            if _out_of_range(command, f) is None:
                unruled.append(f"{command} {flag_name(f)}")
    assert not unruled, f"options without a declared range, choices, check or path: {unruled}"


@pytest.mark.parametrize("case", ALL, ids=[c.id for c in ALL])
def test_a_bad_value_exits_2_with_one_line_naming_the_option(case: Case, stop_after_validation: None,
                                                              capsys: pytest.CaptureFixture) -> None:
    code, lines = _outcome(_argv(case), capsys)
    assert code != "reached", f"{_argv(case)} was let through validation"
    assert code == 2, (code, lines)
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("error: ") and "Traceback" not in line, line
    names = {flag_name(case.field), case.field.name, case.field.name.replace("_", " ")}
    names |= {"--" + n for n in (case.field.metadata.get("flag") or "").split("|") if n}
    assert any(n in line for n in names), f"{line!r} names none of {names}"


def test_inspect_refuses_an_empty_and_a_missing_path(capsys: pytest.CaptureFixture) -> None:
    for value in ("", str(ROOT / "no-such-file.pt")):
        code, lines = _outcome(["inspect", value], capsys)
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (value, code, lines)
