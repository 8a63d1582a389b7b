"""`cody inspect`: what a checkpoint or an external encoder is, in a few lines."""

from __future__ import annotations

import os
from pathlib import Path

from .checkpoints import ENCODER_FORMAT, POLICY_FORMAT, SNAPSHOT_FORMAT, read_checkpoint
from .errors import CheckpointError
from .external import is_external, load_external
from .runs import ENCODER, POLICY, SNAPSHOT


def _obs(shape: list[int], frame_stack: int | None, dtype: str) -> str:
    stack = f", {frame_stack} stacked RGB frames" if frame_stack else ""
    return f"{' x '.join(map(str, shape))} {dtype}{stack}"


def describe(path: str | os.PathLike) -> list[tuple[str, str]]:
    """(field, value) lines describing a cody checkpoint, a run folder or an external encoder.

    Raises:
        CheckpointError: a path that is none of these (missing, damaged, another format).
    """
    path = Path(path)
    if is_external(path):
        enc = load_external(path)
        s = enc.spec
        return [("kind", "external encoder (TorchScript + JSON sidecar)"), ("name", s.name), ("task", s.task),
                ("observation", _obs(list(s.obs_shape), s.frame_stack,
                                     "uint8 0-255" if s.input == "uint8" else "float32 0-1")),
                ("channel order", s.channel_order), ("camera", str(s.camera)), ("latent size", str(s.latent_dim)),
                ("source", s.source or "(not given)"), ("files", f"{enc.path}, {enc.network}")]
    if path.is_dir():
        files = [name for name in (ENCODER, POLICY, SNAPSHOT) if (path / name).is_file()]
        main = next((name for name in (ENCODER, POLICY) if name in files), None)
        if main is None:
            raise CheckpointError(f"{path}: a folder without {ENCODER} or {POLICY}: not a run folder")
        lines = describe(path / main)
        return [("run folder", f"{path} ({', '.join(files)})"), *lines]
    data = read_checkpoint(path, None, mmap=True)
    kind = {ENCODER_FORMAT: "cody encoder checkpoint", POLICY_FORMAT: "cody policy checkpoint",
            SNAPSHOT_FORMAT: "cody training snapshot (resume state)"}.get(data["format"], data["format"])
    lines = [("kind", f"{kind}, format version {data.get('format_version')}")]
    if data["format"] == SNAPSHOT_FORMAT:
        return lines + [("env step", str(data.get("env_step", "?")))]
    cfg = data.get("config", {})
    arch = data.get("arch", {})
    observation = _obs(list(data.get("obs_shape", [])), cfg.get("frame_stack"), "uint8 0-255")
    if arch.get("type") == "identity":
        observation = "proprioceptive state (no pixel encoder)"
    lines += [("task", str(data.get("task", "?"))), ("method", str(data.get("method", "?"))),
              ("env step", str(data.get("env_step", "?"))), ("observation", observation),
              ("latent size", str(data.get("latent_dim", arch.get("latent_dim", "?"))))]
    if arch.get("type") == "external":
        lines.append(("encoder", f"external, frozen, in {arch.get('sidecar')} (not in this file)"))
    if data.get("extras"):
        lines.append(("extras", ", ".join(sorted(data["extras"]))))
    lines.append(("source", f"cody_tools {data.get('cody_tools_version', '?')}, torch "
                            f"{data.get('torch_version', '?')}, seed {data.get('seed', '?')}"))
    return lines
