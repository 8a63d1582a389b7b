"""Versioned, safe checkpoint files: encoder.pt, policy.pt and snapshot.pt.

Each file is a dict of tensors and plain metadata written atomically with ``torch.save``
and read with ``torch.load(..., weights_only=True)``: loading never unpickles objects.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from .errors import CheckpointError
from .fileio import atomic_write
from .networks import ActionEncoder, Actor, PixelEncoder, TransitionModel, make_encoder

FORMAT_VERSION = 1
ENCODER_FORMAT = "cody_tools.encoder"
POLICY_FORMAT = "cody_tools.policy"
SNAPSHOT_FORMAT = "cody_tools.snapshot"


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file in the same folder, then rename over ``path``."""
    atomic_write(path, lambda tmp: torch.save(obj, tmp))


# reading
def _load_failure_message(path: Path, exc: Exception) -> str:
    """One line for a torch.load failure: pickled objects refused (naming the global they
    need), or a file that is not a checkpoint at all (random bytes, truncated, another format)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if "Unsupported global" in ln:
            return (f"{path}: refused to load: the file holds pickled Python objects, which "
                    f"cody_tools never unpickles ({ln[:160]})")
    return (f"{path}: not a cody_tools checkpoint, or a damaged one (torch cannot read it as a "
            f"tensor file: truncated, another format, or not a torch.save file)")


def read_checkpoint(path: str | os.PathLike, expected_format: str | None, mmap: bool = False) -> dict:
    """Load a cody checkpoint safely and check its format name and version.

    With ``mmap`` the tensors map the file instead of being read into memory (snapshots: the
    replay is copied from the file into the ring without a second copy in RAM). An
    ``expected_format`` of None accepts any cody checkpoint (``checkpoint_format``).

    Raises:
        CheckpointError: missing file, not a cody checkpoint of ``expected_format``,
            a newer format version, or a file that holds pickled objects.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True, mmap=mmap)
    except Exception as exc:  # the safe unpickler refuses anything but tensors and plain data
        raise CheckpointError(_load_failure_message(path, exc)) from None
    if not isinstance(data, dict) or "format" not in data:
        raise CheckpointError(f"{path}: not a cody_tools checkpoint (no 'format' field)")
    if expected_format is not None and data["format"] != expected_format:
        raise CheckpointError(f"{path}: is a '{data['format']}' file, expected '{expected_format}'")
    version = data.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {version} is newer than this cody_tools "
                              f"reads (<= {FORMAT_VERSION}); upgrade cody_tools")
    return data


def checkpoint_format(path: str | os.PathLike) -> str:
    """Which cody checkpoint a file is: ``ENCODER_FORMAT``, ``POLICY_FORMAT`` or ``SNAPSHOT_FORMAT``.

    Read like ``read_checkpoint`` (safely; memory-mapped, so a large snapshot costs little).

    Raises:
        CheckpointError: see ``read_checkpoint``.
    """
    return str(read_checkpoint(path, None, mmap=True)["format"])


# encoder
# encoder types a checkpoint holds the weights of (networks.make_encoder builds them)
STORED_TYPES = ("pixel", "identity")


def encoder_arch(encoder: nn.Module) -> dict[str, Any]:
    """Plain description from which ``build_encoder`` rebuilds the module.

    An encoder that lives in a file of its own says what a checkpoint records of it with
    ``checkpoint_arch()`` (a reference, whose type is not one of ``STORED_TYPES``).
    """
    named = getattr(encoder, "checkpoint_arch", None)
    if callable(named):
        return named()
    pixels = isinstance(encoder, PixelEncoder)
    arch = {"type": "pixel" if pixels else "identity", "obs_shape": list(encoder.obs_shape),
            "latent_dim": int(encoder.latent_dim)}
    if pixels:
        arch["num_filters"] = int(encoder.convs[0].out_channels)
    return arch


def stores_weights(encoder: nn.Module) -> bool:
    """Whether a checkpoint holds ``encoder``'s weights (False: it names a file of its own)."""
    return encoder_arch(encoder)["type"] in STORED_TYPES


def build_encoder(arch: dict[str, Any]) -> nn.Module:
    """Rebuild an encoder (random weights) from its ``encoder_arch``."""
    return make_encoder(tuple(arch["obs_shape"]), arch["type"] == "pixel", arch["latent_dim"],
                        arch.get("num_filters", 32))


def _header(fmt: str, meta: dict[str, Any]) -> dict[str, Any]:
    return {"format": fmt, "format_version": FORMAT_VERSION, **meta}


def save_encoder(path: str | os.PathLike, encoder: nn.Module, meta: dict[str, Any],
                 extras: dict[str, dict[str, torch.Tensor]] | None = None) -> None:
    """Write encoder.pt: weights, architecture and metadata (task, method, env_step, config, ...).

    ``extras`` holds further state dicts, e.g. the action encoder and transition model.
    """
    arch = encoder_arch(encoder)
    data = _header(ENCODER_FORMAT, {**meta, "obs_shape": arch["obs_shape"],
                                    "latent_dim": arch["latent_dim"], "arch": arch})
    data["encoder"] = {k: v.detach().cpu() for k, v in encoder.state_dict().items()}
    data["extras"] = {n: {k: v.detach().cpu() for k, v in sd.items()} for n, sd in (extras or {}).items()}
    atomic_save(data, path)


@dataclass
class LoadedEncoder:
    """A trained encoder ready for analysis.

    Attributes:
        encoder: the network, in eval mode.
        meta: every metadata field of the file (task, method, env_step, obs_shape, config, ...).
        device: where the encoder lives.
    """

    encoder: nn.Module
    meta: dict[str, Any]
    device: torch.device

    @torch.no_grad()
    def encode(self, obs: np.ndarray | torch.Tensor, batch_size: int = 256) -> np.ndarray:
        """Latents of stacked observations: (N, *obs_shape) -> float32 array (N, latent_dim)."""
        obs_t = torch.as_tensor(obs)
        expected = tuple(self.meta["obs_shape"])
        if obs_t.ndim != len(expected) + 1 or tuple(obs_t.shape[1:]) != expected:
            raise ValueError(f"expected observations of shape (N, {', '.join(map(str, expected))}), "
                             f"got {tuple(obs_t.shape)}")
        out = [self.encoder(obs_t[i:i + batch_size].to(self.device)).float().cpu()
               for i in range(0, obs_t.shape[0], batch_size)]
        if not out:
            return np.zeros((0, self.meta["latent_dim"]), dtype=np.float32)
        return torch.cat(out).numpy()


def load_encoder(path: str | os.PathLike, device: str | torch.device = "cpu") -> LoadedEncoder:
    """Load encoder.pt safely (``weights_only=True``).

    Raises:
        CheckpointError: see ``read_checkpoint``.
    """
    data = read_checkpoint(path, ENCODER_FORMAT)
    try:
        encoder = build_encoder(data["arch"])
        encoder.load_state_dict(data["encoder"])
    except (KeyError, RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{path}: encoder weights do not match its architecture ({exc})") from None
    dev = torch.device(device)
    meta = {k: v for k, v in data.items() if k not in ("encoder", "extras")}
    meta["extras"] = sorted(data.get("extras", {}))
    return LoadedEncoder(encoder.to(dev).eval(), meta, dev)


def load_dynamics(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[nn.Module, nn.Module] | None:
    """The action encoder and transition model stored in encoder.pt's extras, or None.

    Returns (psi, g) in eval mode: ``g(z, psi(a))`` predicts the next latent.
    """
    data = read_checkpoint(path, ENCODER_FORMAT)
    extras = data.get("extras", {})
    if "transition" not in extras or "action_encoder" not in extras:
        return None
    cfg = data["config"]
    psi = ActionEncoder(int(data["action_dim"]), cfg["action_embed_dim"], cfg["action_hidden_dim"],
                        cfg["dynamics_layernorm"])
    g = TransitionModel(data["latent_dim"], cfg["action_embed_dim"], cfg["transition_hidden_dim"],
                        cfg["dynamics_layernorm"])
    try:
        psi.load_state_dict(extras["action_encoder"])
        g.load_state_dict(extras["transition"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: dynamics weights do not match the config ({exc})") from None
    return psi.to(device).eval(), g.to(device).eval()


# policy
def save_policy(path: str | os.PathLike, encoder: nn.Module, actor: Actor, meta: dict[str, Any]) -> None:
    """Write policy.pt: the encoder and actor needed to act, plus metadata.

    An encoder that lives in its own file (``stores_weights`` False) stays there: policy.pt
    records its ``checkpoint_arch`` (for an external encoder, its sidecar and digest).
    """
    arch = encoder_arch(encoder)
    data = _header(POLICY_FORMAT, {**meta, "obs_shape": arch["obs_shape"], "arch": arch,
                                   "action_dim": int(actor.net[-1].out_features // 2),
                                   "hidden_dim": int(actor.net[0].out_features),
                                   "log_std_bounds": [actor.log_std_min, actor.log_std_max]})
    data["encoder"] = {k: v.detach().cpu() for k, v in encoder.state_dict().items()} \
        if arch["type"] in STORED_TYPES else {}
    data["actor"] = {k: v.detach().cpu() for k, v in actor.state_dict().items()}
    atomic_save(data, path)


@dataclass
class LoadedPolicy:
    """A trained policy: ``act`` maps one stacked observation to an action in [-1, 1]."""

    encoder: nn.Module
    actor: Actor
    meta: dict[str, Any]
    device: torch.device

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        x = torch.as_tensor(obs, device=self.device).unsqueeze(0)
        mean, sample, _ = self.actor(self.encoder(x))
        return (mean if deterministic else sample)[0].cpu().numpy()


Referenced = Callable[[dict[str, Any], Path], nn.Module]


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu",
                referenced: Referenced | None = None) -> LoadedPolicy:
    """Load policy.pt safely. Raises CheckpointError like ``load_encoder``.

    ``referenced(arch, path)`` builds an encoder the file names instead of holding
    (``cody_tools.encoders.load_policy`` passes the one that opens and checks it).
    """
    data = read_checkpoint(path, POLICY_FORMAT)
    arch = data.get("arch", {})
    if arch.get("type") not in STORED_TYPES and referenced is None:
        raise CheckpointError(f"{path}: its encoder lives in another file ({arch.get('sidecar', arch.get('type'))}); "
                              "load it with cody_tools.encoders.load_policy")
    try:
        if arch["type"] in STORED_TYPES:
            encoder = build_encoder(arch)
            encoder.load_state_dict(data["encoder"])
        else:
            encoder = referenced(arch, Path(path))
        lo, hi = data["log_std_bounds"]
        actor = Actor(arch["latent_dim"], data["action_dim"], data["hidden_dim"], lo, hi)
        actor.load_state_dict(data["actor"])
    except (KeyError, RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{path}: policy weights do not match its architecture ({exc})") from None
    dev = torch.device(device)
    meta = {k: v for k, v in data.items() if k not in ("encoder", "actor")}
    return LoadedPolicy(encoder.to(dev).eval(), actor.to(dev).eval(), meta, dev)


# snapshot
def save_snapshot(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Write snapshot.pt: everything needed to resume (agent, replay, counters, RNG states)."""
    atomic_save(_header(SNAPSHOT_FORMAT, state), path)


def load_snapshot(path: str | os.PathLike) -> dict[str, Any]:
    """Read snapshot.pt safely, its tensors memory-mapped from the file."""
    return read_checkpoint(path, SNAPSHOT_FORMAT, mmap=True)
