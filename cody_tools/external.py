"""Encoders from other codebases: a TorchScript file of the network plus a JSON sidecar.

A researcher exports their own encoder (DrQ-v2, CURL, SAC-AE, ...) once with
``export_encoder``; the analysis tools then load it like a cody checkpoint. Loading never
imports user code and never unpickles objects: the network is a TorchScript archive (its code
is TorchScript, its tensors are tensors), the sidecar is JSON. The sidecar says what the
encoder expects, and ``ExternalEncoder.encode`` adapts cody's observations to it (frame stack,
image size, channel order, dtype and scaling).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .checkpoints import load_encoder
from .envs import get_task
from .errors import CheckpointError, UsageError
from .fileio import atomic_write, atomic_write_text, file_digest
from .runs import encoder_file

FORMAT = "cody_tools.external_encoder"
FORMAT_VERSION = 1
INPUTS = ("uint8", "float01")        # uint8 in 0..255, or float32 in 0..1
CHANNEL_ORDERS = ("rgb", "bgr")
CODY_CAMERA = 0                      # the camera cody's observations come from (envs.py)


@dataclass(frozen=True)
class ExternalSpec:
    """What an external encoder expects and gives, as its sidecar states it.

    Attributes:
        name: a short label (tables, legends).
        task: the task it was trained on, e.g. ``cartpole-swingup``.
        frame_stack: frames per observation, stacked along channels (3 per frame).
        image_size: side of the square frames in pixels.
        latent_dim: size of the latent it returns.
        input: ``uint8`` (0..255) or ``float01`` (float32, 0..1).
        channel_order: ``rgb`` or ``bgr`` within each frame.
        camera: the MuJoCo camera id of its frames (cody renders camera 0).
        source: free text: where it came from (codebase, run, commit).
    """

    name: str
    task: str
    frame_stack: int
    image_size: int
    latent_dim: int
    input: str = "uint8"
    channel_order: str = "rgb"
    camera: int = CODY_CAMERA
    source: str = ""

    def validate(self) -> None:
        """Raise UsageError on the first field that is not allowed."""
        get_task(self.task)
        for name in ("frame_stack", "image_size", "latent_dim"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise UsageError(f"external encoder {name} must be a positive integer, got {value!r}")
        if self.input not in INPUTS:
            raise UsageError(f"external encoder input must be one of {', '.join(INPUTS)}, got {self.input!r}")
        if self.channel_order not in CHANNEL_ORDERS:
            raise UsageError(f"external encoder channel_order must be one of {', '.join(CHANNEL_ORDERS)}, "
                             f"got {self.channel_order!r}")

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """(3 * frame_stack, image_size, image_size): the input of one observation."""
        return 3 * self.frame_stack, self.image_size, self.image_size


def sidecar_of(path: str | os.PathLike) -> Path:
    """The sidecar of a network file: ``enc.pt`` -> ``enc.json`` (a .json path is its own)."""
    path = Path(path)
    return path if path.suffix == ".json" else path.with_suffix(".json")


def is_external(path: str | os.PathLike) -> bool:
    """Whether ``path`` names an external encoder: its sidecar exists and says so."""
    side = sidecar_of(path)
    if not side.is_file():
        return False
    try:
        return json.loads(side.read_text()).get("format") == FORMAT
    except (ValueError, AttributeError, UnicodeDecodeError):
        return False


def checkpoint_name(path: str | os.PathLike) -> str:
    """A short name for tables and titles: an external encoder's file stem (``drq`` for
    ``drq.json``), a cody checkpoint's run folder (``cartpole-balance-cody``)."""
    path = Path(path)
    return path.stem if is_external(path) else path.parent.name


def _example(spec: ExternalSpec, n: int = 2) -> torch.Tensor:
    shape = (n, *spec.obs_shape)
    if spec.input == "uint8":
        return torch.randint(0, 256, shape, dtype=torch.uint8)
    return torch.rand(shape)


def _check_output(out: Any, spec: ExternalSpec, n: int, where: str) -> None:
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (n, spec.latent_dim):
        got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise CheckpointError(f"{where}: the encoder returns {got} for {n} observations of shape "
                              f"{spec.obs_shape}, its sidecar says ({n}, {spec.latent_dim})")


def export_encoder(module: nn.Module, example_obs: torch.Tensor | np.ndarray, meta: dict[str, Any],
                   path: str | os.PathLike) -> Path:
    """Write ``module`` as a TorchScript file at ``path`` and its sidecar beside it.

    Args:
        module: the encoder; it maps a batch (N, 3 * frame_stack, H, W) in the input convention
            of ``meta`` to latents (N, latent_dim). It is traced in eval mode.
        example_obs: a batch of at least 2 observations in that convention (tracing input).
        meta: the ``ExternalSpec`` fields (name, task, frame_stack, image_size, latent_dim, and
            optionally input, channel_order, camera, source).
        path: where the network goes, ending in ``.pt``; the sidecar is ``path`` with ``.json``.

    Returns:
        The sidecar's path (what the tools take; the .pt path works too).

    Raises:
        UsageError: a bad meta field, a path not ending in .pt, or an example that does not fit.
        CheckpointError: the module's output disagrees with ``latent_dim``.
    """
    path = Path(path)
    if path.suffix != ".pt":
        raise UsageError(f"external encoder path must end in .pt, got {path}")
    unknown = set(meta) - {f.name for f in fields(ExternalSpec)}
    if unknown:
        raise UsageError(f"unknown sidecar field(s) {', '.join(sorted(unknown))}; "
                         f"known: {', '.join(f.name for f in fields(ExternalSpec))}")
    spec = ExternalSpec(**meta)
    spec.validate()
    x = torch.as_tensor(example_obs)
    if x.ndim != 4 or tuple(x.shape[1:]) != spec.obs_shape or len(x) < 2:
        raise UsageError(f"example_obs must be (N >= 2, {', '.join(map(str, spec.obs_shape))}), got {tuple(x.shape)}")
    module = module.eval()
    with torch.no_grad():
        _check_output(module(x), spec, len(x), "export_encoder")
        with warnings.catch_warnings():  # TorchScript is deprecated upstream, still loadable everywhere
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(module, x)
            atomic_write(path, lambda tmp: torch.jit.save(traced, str(tmp)))
    side = {"format": FORMAT, "format_version": FORMAT_VERSION, "file": path.name, **asdict(spec)}
    return atomic_write_text(sidecar_of(path), json.dumps(side, indent=2) + "\n")


def adapt_obs(obs: torch.Tensor, spec: ExternalSpec, where: str | os.PathLike) -> torch.Tensor:
    """cody observations (N, 3k, H, W) uint8 RGB -> ``spec``'s input: the newest ``frame_stack``
    frames, resized to ``image_size``, channels reordered, dtype and scaling as declared."""
    k, size = spec.frame_stack, spec.image_size
    if obs.shape[1] % 3 or obs.shape[1] // 3 < k:
        raise UsageError(f"{where}: needs {k} stacked frames, the observations hold {obs.shape[1] // 3}")
    x = obs[:, obs.shape[1] - 3 * k:]                      # the newest k frames
    if spec.channel_order == "bgr":
        x = x.reshape(len(x), k, 3, *x.shape[2:]).flip(2).reshape(x.shape)
    if tuple(x.shape[2:]) != (size, size):
        x = torch.nn.functional.interpolate(x.float(), size=(size, size), mode="bilinear",
                                            align_corners=False, antialias=True)
        x = x.round().clamp(0, 255).to(torch.uint8)
    return x.float() / 255.0 if spec.input == "float01" else x.to(torch.uint8)


class AdaptedEncoder(nn.Module):
    """An external network behind its input adapter: cody observations in, latents out.

    What the trainer holds in place of a ``PixelEncoder`` when a transfer runs on an external
    encoder; it is always frozen (no gradient, eval mode). ``sidecar`` and ``digest`` say which
    file it came from, so a policy trained on it can find and check it again.
    """

    def __init__(self, module: nn.Module, spec: ExternalSpec, sidecar: Path) -> None:
        super().__init__()
        self.net = module.eval()
        for param in self.net.parameters():  # ScriptModules lack requires_grad_
            param.requires_grad_(False)
        self.spec = spec
        self.sidecar = Path(sidecar).resolve()
        self.digest = external_digest(sidecar)
        self.obs_shape = spec.obs_shape
        self.latent_dim = spec.latent_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(adapt_obs(obs, self.spec, self.sidecar)).float()


class ExternalEncoder:
    """An external encoder, loaded: the same ``encoder``, ``meta`` and ``encode`` as a cody
    ``LoadedEncoder``, so every analysis tool takes it.

    ``encode`` takes cody's observations (uint8, (N, 3k, H, W), RGB) and adapts them: the
    newest ``frame_stack`` frames, resized to ``image_size``, channels reordered, scaled.
    """

    def __init__(self, module: torch.jit.ScriptModule, spec: ExternalSpec, path: Path, network: Path) -> None:
        self.encoder = module
        self.spec = spec
        self.path = path          # the sidecar
        self.network = network    # the TorchScript file it names
        self.device = torch.device("cpu")
        task = get_task(spec.task)
        self.meta: dict[str, Any] = {
            "task": task.name, "method": f"external:{spec.name}", "env_step": None,
            "latent_dim": spec.latent_dim, "obs_shape": list(spec.obs_shape),
            "arch": {"type": "pixel", "external": True}, "external": asdict(spec),
            "config": {"frame_stack": spec.frame_stack, "image_size": spec.image_size,
                       "action_repeat": task.action_repeat, "episode_length": 1000},
        }

    def adapt(self, obs: torch.Tensor) -> torch.Tensor:
        """cody observations (N, 3k, H, W) uint8 -> the encoder's input convention."""
        return adapt_obs(obs, self.spec, self.path)

    def training_module(self) -> "AdaptedEncoder":
        """The network with its input adapter as one module, for training heads on it (transfer)."""
        return AdaptedEncoder(self.encoder, self.spec, self.path)

    @torch.no_grad()
    def encode(self, obs: np.ndarray | torch.Tensor, batch_size: int = 256) -> np.ndarray:
        """Latents of stacked cody observations: (N, 3k, H, W) uint8 -> float32 (N, latent_dim)."""
        obs_t = torch.as_tensor(obs)
        if obs_t.ndim != 4:
            raise ValueError(f"expected observations of shape (N, 3k, H, W), got {tuple(obs_t.shape)}")
        out = [self.encoder(self.adapt(obs_t[i:i + batch_size])).float()
               for i in range(0, obs_t.shape[0], batch_size)]
        if not out:
            return np.zeros((0, self.spec.latent_dim), dtype=np.float32)
        return torch.cat(out).numpy()


def read_spec(path: str | os.PathLike) -> tuple[ExternalSpec, Path]:
    """The sidecar's spec and the network file it names.

    Raises:
        CheckpointError: an unreadable sidecar, a missing network file, or a bad field.
    """
    side = sidecar_of(path)
    try:
        data = json.loads(side.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"{side}: not a readable external-encoder sidecar ({exc})") from None
    if data.get("format") != FORMAT:
        raise CheckpointError(f"{side}: not an external-encoder sidecar (format {data.get('format')!r})")
    if int(data.get("format_version", 0)) > FORMAT_VERSION:
        raise CheckpointError(f"{side}: format version {data['format_version']} is newer than this cody_tools reads")
    net = side.parent / str(data.get("file", side.with_suffix(".pt").name))
    if not net.is_file():
        raise CheckpointError(f"{side}: its network file {net} does not exist (export writes both; copy both)")
    try:
        spec = ExternalSpec(**{f.name: data[f.name] for f in fields(ExternalSpec) if f.name in data})
        spec.validate()
    except (TypeError, UsageError) as exc:
        raise CheckpointError(f"{side}: {exc}") from None
    return spec, net


def external_digest(path: str | os.PathLike) -> str:
    """Digest of an external encoder: its sidecar (how inputs are adapted) and the network it names."""
    return file_digest(sidecar_of(path)) + file_digest(read_spec(path)[1])


def load_external(path: str | os.PathLike) -> ExternalEncoder:
    """Load an external encoder from its sidecar or its network file, and check it.

    Raises:
        CheckpointError: see ``read_spec``; a network file that is not TorchScript; an output
            whose shape disagrees with the sidecar.
    """
    spec, net = read_spec(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            module = torch.jit.load(str(net), map_location="cpu")
    except Exception:  # noqa: BLE001 - any failure means the same thing to the user
        raise CheckpointError(f"{net}: not a TorchScript file (export it with "
                              "cody_tools.external.export_encoder, or torch.jit.save)") from None
    module.eval()
    with torch.no_grad():
        try:
            out = module(_example(spec))
        except Exception as exc:  # noqa: BLE001
            raise CheckpointError(f"{net}: the encoder fails on input of shape (2, "
                                  f"{', '.join(map(str, spec.obs_shape))}) {spec.input}: "
                                  f"{str(exc).splitlines()[0][:160]}") from None
    _check_output(out, spec, 2, str(net))
    return ExternalEncoder(module, spec, sidecar_of(path), net)


def require_renderable(enc: Any, path: str | os.PathLike) -> None:
    """Refuse an external encoder whose frames came from another camera than cody renders
    (``enc``: an ``ExternalEncoder`` or a cody ``LoadedEncoder``, which always fits)."""
    camera = enc.meta.get("external", {}).get("camera", CODY_CAMERA)
    if camera != CODY_CAMERA:
        raise UsageError(f"{path} sees camera {camera}; cody renders camera {CODY_CAMERA}, so its "
                         "observations cannot be adapted to it")


def load_any_encoder(path: str | os.PathLike):
    """A cody encoder.pt (or its run folder) or an external encoder (its sidecar or .pt).

    Returns a ``LoadedEncoder`` or an ``ExternalEncoder``: both have ``encoder``, ``meta`` and
    ``encode``. Raises CheckpointError like ``load_encoder`` and ``load_external``.
    """
    return load_external(path) if is_external(path) else load_encoder(encoder_file(path))
