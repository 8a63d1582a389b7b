"""Docs stay in step with the code."""

from pathlib import Path

from cody_tools.config import FIELD_NAMES, config_markdown
from cody_tools.methods import METHODS

DOCS = Path(__file__).resolve().parent.parent / "docs" / "training.md"


def test_config_table_matches_dataclass():
    text = DOCS.read_text()
    table = text.split("<!-- config-table:start -->\n")[1].split("\n<!-- config-table:end -->")[0]
    assert table == config_markdown(), "regenerate the table in docs/training.md"
    for name in FIELD_NAMES:
        assert f"`{name}`" in table


def test_every_method_documented():
    text = DOCS.read_text()
    for name in METHODS:
        assert f"| `{name}` |" in text
