"""Record the payload digest in checkpoints written before digests existed:
`python scripts/seal_checkpoints.py [FOLDER_OR_FILE ...]`.

With no argument: encoder.pt and policy.pt of every folder under checkpoints/ (the shipped
agents; #37 sealed them). Each file is read safely (``weights_only``), its payload digest
(``checkpoints.payload_digest``) added, and it is written again atomically, weights and every
other value unchanged: the file read back must verify and hold the same payload. Idempotent: a
file that records its digest already is left as it is, byte for byte; one whose recorded digest
does not match its payload is damaged and refused (sealing it would hide the damage).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cody_tools.checkpoints import DIGEST_KEY, atomic_save, payload_digest, read_checkpoint
from cody_tools.errors import CheckpointError

CHECKPOINTS = Path(__file__).resolve().parent.parent / "checkpoints"
FILES = ("encoder.pt", "policy.pt")


def seal(path: Path) -> str:
    """Record ``path``'s payload digest unless it has one; what was done, in words.

    Raises:
        CheckpointError: not a cody checkpoint, or a recorded digest its payload does not match.
    """
    data = read_checkpoint(path, None, verify=False)
    if DIGEST_KEY in data:
        read_checkpoint(path, None)  # refuses a payload its digest does not match
        return "already sealed, unchanged"
    digest = payload_digest(data)
    atomic_save({**data, DIGEST_KEY: digest}, path)
    again = read_checkpoint(path, None)  # verifies the digest just written
    if payload_digest(again) != digest or again[DIGEST_KEY] != digest:
        raise CheckpointError(f"{path}: reads back another payload than the one sealed")
    return f"sealed ({digest[:28]}...)"


def files_of(targets: list[Path]) -> list[Path]:
    """The checkpoint files named: a file itself, a folder's encoder.pt and policy.pt."""
    out = []
    for target in targets:
        out += [target] if target.is_file() else [target / name for name in FILES if (target / name).is_file()]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("targets", type=Path, nargs="*",
                        help="checkpoint files or run folders (default: every folder under checkpoints/)")
    args = parser.parse_args()
    targets = args.targets or sorted(p for p in CHECKPOINTS.iterdir() if p.is_dir())
    try:
        for path in files_of(targets):
            print(f"{path}: {seal(path)}")
    except CheckpointError as exc:
        sys.exit(f"error: {exc}")


if __name__ == "__main__":
    main()
