"""Regenerate the config table in docs/training.md from TrainConfig: `make docs`."""

from pathlib import Path

from cody_tools.config import config_markdown

START, END = "<!-- config-table:start -->\n", "\n<!-- config-table:end -->"


def main() -> None:
    path = Path(__file__).resolve().parent.parent / "docs" / "training.md"
    text = path.read_text()
    head, rest = text.split(START)
    _, tail = rest.split(END)
    path.write_text(head + START + config_markdown() + END + tail)


if __name__ == "__main__":
    main()
