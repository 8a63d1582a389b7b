"""The house's structure: imports flow one way, and one module knows what kind an encoder is."""

from __future__ import annotations

import ast
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "cody_tools"
# lower layers first; a module may import its own layer and those below, never one above
LAYERS = (
    ("errors", "fileio", "version", "options", "seeding", "device", "progress", "palette", "metrics", "paper"),
    ("tasks", "method_table", "envs", "networks", "augment", "replay", "config", "methods", "losses",
     "codebase_options"),
    ("checkpoints", "runs", "external", "codebases", "codebase_weights", "agent", "episodes", "media"),  # runs reads a checkpoint's format
    ("encoders",),
)
TOP = len(LAYERS)  # every other module: the commands' library code, analysis, viewer, gym
# the seam: the registry and the sources it registers
SEAM = {"encoders.py", "external.py", "codebases.py"}
KIND_CHECKS = re.compile(
    r"is_external|[\"']external[\"'] (not )?in\b|get\([\"']external|[!=]= ?[\"']external|\[[\"']external[\"']\]"
    r"|__class__\.__name__|\.kind ?(==|!=|in\b)|read_sidecar|network_format|sidecar_of"
    r"|isinstance\([^)]*(CodySource|SidecarSource|TorchScriptSource|ExportSource|AdaptedEncoder|ProgramModule)")


def _name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_name(p): p for p in PACKAGE.rglob("*.py")}


def _imports(name: str, path: Path) -> set[str]:
    """Every cody_tools module ``name`` imports, at the top or inside a function."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package.split(".")[:len(package.split(".")) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module or ""
            out |= {f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return {t for t in out if t in MODULES and t != name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(name: str) -> int:
    short = name.removeprefix("cody_tools.")
    return next((i for i, names in enumerate(LAYERS) if any(short == n or short.startswith(n + ".") for n in names)),
                TOP)


def test_no_circular_imports():
    modules = {n for n, p in MODULES.items() if p.name != "__init__.py"}
    state: dict[str, int] = {}

    def visit(u: str, trail: list[str]) -> None:
        state[u] = 1
        for v in sorted(GRAPH[u] & modules):
            assert state.get(v) != 1, "circular import: " + " -> ".join(trail[trail.index(v):] + [v])
            if v not in state:
                visit(v, trail + [v])
        state[u] = 2

    for u in sorted(modules):
        if u not in state:
            visit(u, [u])


def test_no_import_from_a_lower_layer_to_a_higher_one():
    upward = [f"{u} -> {v}" for u, vs in GRAPH.items() for v in vs if _layer(v) > _layer(u)]
    assert not upward, upward
    assert not any("cody_cli" in p.read_text() for p in MODULES.values())  # nothing imports the CLI


def test_only_the_seam_asks_what_kind_an_encoder_is():
    found = [f"{p.relative_to(PACKAGE.parent)}:{i}: {line.strip()}"
             for p in MODULES.values() if p.name not in SEAM or p.parent != PACKAGE
             for i, line in enumerate(p.read_text().splitlines(), 1) if KIND_CHECKS.search(line)]
    assert not found, "\n".join(found)


def test_the_pattern_catches_what_it_is_for():
    for line in ('if is_external(path):', 'if "external" in enc.meta:', 'arch.get("external")',
                 'arch["type"] == "external"', 'encoder.__class__.__name__ == "AdaptedEncoder"',
                 'if src.kind == "cody":', 'isinstance(enc, ExportSource)'):
        assert KIND_CHECKS.search(line), line


def test_configs_are_checked_by_config_py_not_by_the_training_loop():
    import pytest

    from cody_tools.config import TrainConfig
    from cody_tools.errors import UsageError

    for name in ("sweep.py", "transfer.py"):
        assert "resolve_task_settings" not in (PACKAGE / name).read_text(), name
    with pytest.raises(UsageError, match="--batch-size must be at least 0, got -1"):
        TrainConfig(batch_size=-1).validate()
    assert TrainConfig(task="cartpole-balance").resolved().action_repeat == 8
