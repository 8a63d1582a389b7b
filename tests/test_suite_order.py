"""The suite's own order: the long test files run first under `make test` (tests/conftest.py)."""
import re
from pathlib import Path

import pytest

from conftest import LONG_FILES, pytest_collection_modifyitems

TESTS = Path(__file__).resolve().parent


def test_every_long_file_exists_once():
    assert len(set(LONG_FILES)) == len(LONG_FILES)
    assert [name for name in LONG_FILES if not (TESTS / name).is_file()] == []


def test_make_test_keeps_the_collection_order():
    """Without --no-loadscope-reorder, xdist sorts files by their number of tests instead."""
    makefile = (TESTS.parent / "Makefile").read_text()
    line = next(ln for ln in makefile.splitlines() if "-m pytest" in ln)
    assert "--dist loadfile" in line and "--no-loadscope-reorder" in line
    pin = re.search(r'"pytest-xdist>=([0-9.]+)"', (TESTS.parent / "pyproject.toml").read_text())
    assert pin and tuple(int(p) for p in pin.group(1).split(".")) >= (3, 8)  # the option's first release


class _Item:
    def __init__(self, file: str, name: str):
        self.path = Path("/x/tests") / file
        self.name = name


@pytest.mark.parametrize("seed", range(3))
def test_long_files_go_first_and_each_file_keeps_its_tests_in_order(seed):
    import random

    files = ["test_a.py", LONG_FILES[1], "test_b.py", LONG_FILES[0], "test_c.py"]
    items = [_Item(f, f"{f}::t{i}") for f in files for i in range(3)]
    random.Random(seed).shuffle(files)
    items = [it for f in files for it in items if it.path.name == f]  # files shuffled, tests in order
    short = [f for f in files if f not in LONG_FILES]
    pytest_collection_modifyitems(items)
    assert [it.name for it in items] == [f"{f}::t{i}" for f in [LONG_FILES[0], LONG_FILES[1], *short]
                                         for i in range(3)]
