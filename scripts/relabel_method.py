"""Relabel a run folder whose method was misnamed: `python scripts/relabel_method.py FOLDER NEW`.

Used once, for 0.1's `pixel-sac`, which shifted its observations and so was RAD: the folder's
config.json, encoder.pt and policy.pt get ``method = NEW`` and a ``relabelled`` note; the
weights are untouched. Writes are atomic; nothing else in the folder changes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from cody_tools.checkpoints import atomic_save
from cody_tools.fileio import atomic_write_text
from cody_tools.methods import get_method


def relabel(folder: Path, new: str) -> str:
    get_method(new)
    cfg = json.loads((folder / "config.json").read_text())
    old = cfg["method"]
    made_by = torch.load(folder / "encoder.pt", map_location="cpu", weights_only=True)["cody_tools_version"]
    note = f"trained as '{old}' by cody_tools {made_by}; relabelled '{new}'"
    cfg.update(method=new, relabelled=note)
    for name in ("encoder.pt", "policy.pt"):
        data = torch.load(folder / name, map_location="cpu", weights_only=True)
        data["method"], data["config"] = new, cfg
        atomic_save(data, folder / name)
    atomic_write_text(folder / "config.json", json.dumps(cfg, indent=2, sort_keys=True) + "\n")
    return note


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("method")
    args = parser.parse_args()
    print(relabel(args.folder, args.method))


if __name__ == "__main__":
    main()
