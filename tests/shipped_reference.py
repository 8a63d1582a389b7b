"""What the shipped checkpoints compute on fixed inputs, and the reference file that records it.

``python tests/shipped_reference.py`` (from the repository root) writes
tests/data/shipped_outputs.json from the files in checkpoints/ as they are; it was run once,
on the files as shipped before they were re-sealed with payload digests (#37), so
tests/test_shipped_checkpoints.py can check that re-sealing changed no weight.
``python tests/shipped_reference.py <folder>...`` adds the entries of folders shipped later
(already sealed when trained), each with the torch and CPU it was recorded on. For each shipped
folder it records:

- each file's payload digest (``checkpoints.payload_digest``: every tensor's bytes and every
  value but the digest field) and the SHA-256 of the file it was read from;
- the latents of ``INPUTS`` under encoder.pt, the deterministic actions of policy.pt on them,
  and for CoDy the next latents its dynamics model predicts for those latents and actions,
  computed with torch on one thread, as float32 values (JSON floats hold them exactly).
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
CHECKPOINTS = ROOT / "checkpoints"
REFERENCE = Path(__file__).resolve().parent / "data" / "shipped_outputs.json"
SHIPPED = ("cartpole-balance-cody", "cartpole-balance-pixel-sac", "cartpole-balance-rad", "walker-walk-cody")
INPUT_SEED = 37
INPUTS_MADE = (f"np.random.default_rng({INPUT_SEED}).integers(0, 256, (3, 9, 84, 84), dtype=np.uint8), "
               "then an all-zero observation: 4 stacked observations (9, 84, 84) uint8")


def inputs() -> np.ndarray:
    """The fixed observations: 3 of uniform noise and one all zero, (4, 9, 84, 84) uint8."""
    noise = np.random.default_rng(INPUT_SEED).integers(0, 256, (3, 9, 84, 84), dtype=np.uint8)
    return np.concatenate([noise, np.zeros((1, 9, 84, 84), dtype=np.uint8)])


def _raw(path: Path) -> dict[str, Any]:
    return torch.load(path, map_location="cpu", weights_only=True)


def outputs(folder: Path) -> dict[str, Any]:
    """Latents, deterministic actions and (CoDy) predicted next latents of ``inputs()`` under
    ``folder``'s encoder.pt and policy.pt, each a float32 array, torch on one thread."""
    from cody_tools.checkpoints import load_dynamics, load_encoder, load_policy

    obs = inputs()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        enc, pol = load_encoder(folder / "encoder.pt"), load_policy(folder / "policy.pt")
        out = {"latents": enc.encode(obs), "actions": np.stack([pol.act(o) for o in obs]).astype(np.float32)}
        dynamics = load_dynamics(folder / "encoder.pt")
        if dynamics is not None:
            psi, g = dynamics
            with torch.no_grad():
                z, a = torch.as_tensor(out["latents"]), torch.as_tensor(out["actions"])
                out["predicted"] = g(z, psi(a)).numpy()
    finally:
        torch.set_num_threads(threads)
    return out


def file_record(path: Path) -> dict[str, str]:
    """A file's payload digest and the SHA-256 of its bytes."""
    from cody_tools.checkpoints import payload_digest

    return {"payload_digest": payload_digest(_raw(path)), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def load_reference() -> dict[str, Any]:
    """The reference file, its arrays as float32."""
    data = json.loads(REFERENCE.read_text())
    for entry in data["checkpoints"].values():
        entry["outputs"] = {k: np.asarray(v, dtype=np.float32) for k, v in entry["outputs"].items()}
    return data


def _record(name: str) -> dict[str, Any]:
    folder = CHECKPOINTS / name
    return {"files": {f: file_record(folder / f) for f in ("encoder.pt", "policy.pt")},
            "outputs": {k: v.tolist() for k, v in outputs(folder).items()}}


def _environment() -> dict[str, Any]:
    return {"torch": torch.__version__, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "machine": platform.machine(), "threads": 1}


def add(names: list[str]) -> None:
    """Add the entries of folders shipped later, each with the environment it was recorded in;
    the existing entries (the files as they were before sealing) are kept as they are."""
    data = json.loads(REFERENCE.read_text())
    taken = [n for n in names if n in data["checkpoints"]]
    if taken:
        raise SystemExit(f"already recorded: {', '.join(taken)} (an entry is written once)")
    for name in names:
        data["checkpoints"][name] = {**_record(name), "recorded_in": _environment()}
    REFERENCE.write_text(json.dumps(data, indent=1) + "\n")
    print(f"added {', '.join(names)} to {REFERENCE}", file=sys.stderr)


def main() -> None:
    """No arguments: write the file anew for ``SHIPPED`` (done once, before sealing); folder
    names: add their entries (``add``)."""
    if len(sys.argv) > 1:
        add(sys.argv[1:])
        return
    data = {"made_by": "python tests/shipped_reference.py (see its docstring)",
            "inputs": INPUTS_MADE, **_environment(),
            "checkpoints": {name: _record(name) for name in SHIPPED}}
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {REFERENCE}", file=sys.stderr)


if __name__ == "__main__":
    main()
