"""Every option of every command, given a wrong type, an out-of-range value and an empty value.

The cases come from the config dataclasses (each field's type and declared rule, options.py), so
a new option is walked without touching this file. Each case must exit 2 with one line on stderr
that names the option, before any work starts: the config's ``validate`` is wrapped to stop the
command right after it, and a case that gets there was let through. The same configs built in
Python get each field a value of another type than it declares (the Python walk, at the end).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Iterator

import pytest

from cli.common import _annotation
from cli.main import app, run
from cody_tools.config import TrainConfig
from cody_tools.errors import UsageError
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


# Python callers ---------------------------------------------------------------------------------
# the same configs built in Python, where no command line converts the text first: every field
# (those the command line does not set too) given a value of another type than it declares

# what each config needs besides its defaults to pass validation
REQUIRED: dict[str, dict[str, Any]] = {
    "ReportConfig": {"root": RESULTS}, "SweepConfig": {"tasks": ["cartpole-swingup"], "methods": ["cody"]},
    "TransferConfig": {"src": "cartpole-balance", "dst": "cartpole-swingup"}, "VideoConfig": {"checkpoint": CODY},
    "TsneConfig": {"checkpoint": CODY}, "MarkovConfig": {"checkpoints": [CODY]}, "BrowseConfig": {"checkpoints": [CODY]},
    "EvaluateConfig": {"checkpoint": CODY}, "GymConfig": {"env_id": "cody/cartpole-swingup-v0"},
}
# a value of each declared type but the one named (bool is no int, and an int no bool)
WRONG: dict[str, list[Any]] = {
    "int": ["3", True, 2.5, None], "float": ["0.5", True, None], "bool": [1, "yes", None], "str": [3, Path("x"), None],
    "list[str]": ["a", [3], ("a",), None], "list[int]": ["1", ["1"], [True], None], "dict": [[], None],
}


def _configs() -> list[type]:
    found = {getattr(cb, "config_class", None) for cb in _commands().values()}
    return sorted((c for c in found | {TrainConfig} if c is not None), key=lambda c: c.__name__)


def _type_cases() -> list[tuple[type, dataclasses.Field, Any]]:
    out = []
    for cls in _configs():
        for f in dataclasses.fields(cls):
            declared = [k.strip() for k in str(f.type).split("|")]
            base = declared[0].split("[", 1)[0] if declared[0].startswith("dict") else declared[0]
            assert base in WRONG, f"{cls.__name__}.{f.name}: no wrong values for its type {f.type}"
            out += [(cls, f, v) for v in WRONG[base] if not (v is None and "None" in declared)]
    return out


TYPE_CASES = _type_cases()


def test_the_type_walk_covers_every_config() -> None:
    assert {c for c, _, _ in TYPE_CASES} == set(_configs())
    assert len(TYPE_CASES) > 300, len(TYPE_CASES)


@pytest.mark.parametrize("cls", _configs(), ids=lambda c: c.__name__)
def test_each_config_passes_as_built(cls: type) -> None:
    cls(**REQUIRED.get(cls.__name__, {})).validate()  # else a type case could fail for another reason


@pytest.mark.parametrize("case", TYPE_CASES, ids=[f"{c.__name__}-{f.name}-{v!r}" for c, f, v in TYPE_CASES])
def test_a_value_of_another_type_is_refused_in_one_line(case: tuple[type, dataclasses.Field, Any]) -> None:
    cls, f, value = case
    cfg = dataclasses.replace(cls(**REQUIRED.get(cls.__name__, {})), **{f.name: value})
    with pytest.raises(UsageError) as err:
        cfg.validate()
    message = str(err.value)
    assert "\n" not in message, message
    assert message.startswith(f"{flag_name(f)} must be "), message
    assert f"got {value!r}" in message, message


def test_an_int_is_a_number_and_none_is_an_optional_value() -> None:
    TrainConfig(discount=1, tmi_weight=100, actor_log_std_max=2).validate()
    cli = {c.__name__: c for c in _configs()}
    cli["GymConfig"]("cody/cartpole-swingup-v0", frame_stack=None, camera_id=None).validate()
    cli["SweepConfig"](["cartpole-swingup"], ["cody"], steps=None, gpus_per_run=1, cpus_per_run=2).validate()
    with pytest.raises(UsageError, match=r"^--batch-size must be a whole number \(int\), got '64' \(str\)$"):
        cli["SweepConfig"](["cartpole-swingup"], ["cody"], overrides={"batch_size": "64"}).validate()
