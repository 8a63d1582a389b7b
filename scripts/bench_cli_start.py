"""Time how soon `cody` answers, in fresh processes: `python scripts/bench_cli_start.py [TREE ...]`.

Each TREE is a checkout of this repository (default: this one; give an older one made with
``git archive <commit> cody_tools cli | tar -x -C DIR`` to compare). For each case (``cody
--help``, ``cody train --help``, ``cody markov --help``, a mistyped option) each tree runs ``--repeats`` times, one tree after
the other: run between torch-importing processes, a light start takes two to three times longer
(their imports push its files out of the CPU caches and the page cache). Each run is a new Python
process started in the tree (``from cli.main import main``), after one untimed run per tree that
writes the bytecode caches. Prints a Markdown table of the median and range of the wall time and
the median CPU time (user + system), and the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

CASES = {"cody --help": ["--help"], "cody train --help": ["train", "--help"],
         "cody markov --help": ["markov", "--help"], "cody train --stepz 10": ["train", "--stepz", "10"]}
CODE = "import sys; sys.argv[0] = 'cody'; from cli.main import main; main()"


def run_once(tree: Path, args: list[str]) -> tuple[float, float, int]:
    """(wall s, CPU s, exit code) of one ``cody ARGS`` in a new process started in ``tree``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", CODE, *args], cwd=tree, capture_output=True,
                          env={**os.environ, "COLUMNS": "100"})
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("trees", nargs="*", type=Path, default=[Path(__file__).resolve().parents[1]])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    load = os.getloadavg()
    times: dict[tuple[str, Path], list[tuple[float, float, int]]] = {}
    for tree in args.trees:
        run_once(tree, ["--help"])  # bytecode caches written, untimed
        for case, argv in CASES.items():
            times[(case, tree)] = [run_once(tree, argv) for _ in range(args.repeats)]
    print("| command | tree | wall s, median (range) | CPU s, median | exit |")
    print("|---|---|---:|---:|---:|")
    for case in CASES:
        for tree in args.trees:
            walls = [w for w, _, _ in times[(case, tree)]]
            cpus = [c for _, c, _ in times[(case, tree)]]
            codes = sorted({code for _, _, code in times[(case, tree)]})
            print(f"| `{case}` | {tree} | {statistics.median(walls):.2f} ({min(walls):.2f}-{max(walls):.2f}) | "
                  f"{statistics.median(cpus):.2f} | {','.join(map(str, codes))} |")
    end = os.getloadavg()
    print(f"\nload average (1, 5, 15 min): {load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f} before; "
          f"{end[0]:.1f}, {end[1]:.1f}, {end[2]:.1f} after; {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
