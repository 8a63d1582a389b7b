"""run_info.json names the commit a run was trained from (and whether tracked files differed)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cody_tools.version import source_commit

ROOT = Path(__file__).resolve().parent.parent


def test_the_commit_is_the_checkouts_head():
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("the tests do not run from a git checkout")
    status = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                            capture_output=True, text=True).stdout
    assert source_commit() == {"commit": head.stdout.strip(), "modified": bool(status.strip())}


def test_a_package_outside_its_checkout_records_no_commit(tmp_path):
    # a copy inside another project's repository: that repository's commit is not the package's
    other = tmp_path / "project"
    (other / "lib").mkdir(parents=True)
    subprocess.run(["git", "init", "-q", str(other)], check=True)
    shutil.copytree(ROOT / "cody_tools", other / "lib" / "cody_tools",
                    ignore=shutil.ignore_patterns("__pycache__"))
    code = "from cody_tools.version import source_commit; print(source_commit())"
    out = subprocess.run([sys.executable, "-c", code], cwd=other / "lib", capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(other / "lib")})
    assert out.stdout.strip() == "{'commit': None, 'modified': None}", out.stderr
