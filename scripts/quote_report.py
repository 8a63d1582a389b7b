"""Quote a shipped report's table.md into docs/transfer.md, between its markers
``<!-- NAME-table -->`` and ``<!-- /NAME-table -->`` (tests/test_sweep_report.py checks they agree).

usage: python scripts/quote_report.py transfer-cartpole   (from the repository root, after
``cody report docs/results/transfer-cartpole ...`` has re-made docs/results/transfer-cartpole/report/)
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def quote(name: str, page: Path = ROOT / "docs" / "transfer.md") -> None:
    """Replace the text between the page's markers for ``name`` with its report's table.md."""
    table = (ROOT / "docs" / "results" / name / "report" / "table.md").read_text().strip()
    text = page.read_text()
    start, end = f"<!-- {name}-table -->\n", f"\n<!-- /{name}-table -->"
    if text.count(start) != 1 or text.count(end) != 1:
        sys.exit(f"{page}: expected one {start.strip()} and one {end.strip()}")
    head, rest = text.split(start)
    tail = rest.split(end)[1]
    tmp = page.with_suffix(".md.tmp")
    tmp.write_text(head + start + table + end + tail)
    tmp.replace(page)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__.strip().splitlines()[3])
    quote(sys.argv[1])
