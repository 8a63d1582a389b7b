"""Encoders from other codebases: a network file plus a JSON sidecar, in one of two formats.

A researcher exports their own encoder (DrQ-v2, CURL, SAC-AE, ...) once with
``export_encoder``; every command then takes it through ``cody_tools.encoders`` like a cody
checkpoint. Two network formats, one sidecar:

- ``export`` (recommended): ``NAME.pt2``, a ``torch.export`` program saved with
  ``torch.export.save``. ``torch.export.load`` may unpickle parts of an archive, so
  ``read_program`` first checks the archive's members, payload configs and graph (see there)
  and loads the bytes it checked, from memory.
- ``torchscript``: ``NAME.pt``, ``torch.jit.trace`` saved with ``torch.jit.save`` (deprecated
  upstream since torch 2.13, still loadable). The archive holds TorchScript code and tensors.

The sidecar says what the encoder expects, and ``adapt_obs`` turns cody's observations into
that (frame stack, image size, channel order, dtype and scaling); each field's type and value
are checked when it is read. Both files are read once and loaded from those bytes, so a
source's digest is that of what it loaded. The two sources here implement
``cody_tools.encoders.EncoderSource``; that module's registry picks between them.
"""

from __future__ import annotations

import io
import json
import os
import re
import warnings
import zipfile
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from .envs import CHANNEL_ORDERS, CODY_CAMERA, OBS_INPUTS, ObservationSpec, get_task
from .errors import CheckpointError, UsageError
from .fileio import atomic_write, atomic_write_bytes, atomic_write_text, bytes_digest, file_digest, parse_json_object

FORMAT = "cody_tools.external_encoder"
# 1: TorchScript (no "network" field); 2: the "network" field names the format (torchscript, export)
FORMAT_VERSION = 2
NETWORKS = {"torchscript": ".pt", "export": ".pt2"}   # network format -> file suffix
INPUTS = OBS_INPUTS


@dataclass(frozen=True)
class ExternalSpec:
    """What an external encoder expects and gives, as its sidecar states it.

    Attributes:
        name: a short label (legends).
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

    def validate(self, spell: Callable[[Any], str] = repr) -> None:
        """Raise UsageError on the first field whose type or value is not allowed, naming the
        field, its value (written by ``spell``: ``json.dumps`` for a sidecar) and what is allowed."""
        def refuse(name: str, allowed: str) -> UsageError:
            return UsageError(f"external encoder {name} must be {allowed}, got {spell(getattr(self, name))}")

        for name in ("name", "task"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name).strip():
                raise refuse(name, "a non-empty string")
        if not isinstance(self.source, str):
            raise refuse("source", "a string")
        get_task(self.task)
        for name in ("frame_stack", "image_size", "latent_dim"):
            if not _is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise refuse(name, "a positive integer")
        if not isinstance(self.input, str) or self.input not in INPUTS:
            raise refuse("input", f"one of {', '.join(INPUTS)}")
        if not isinstance(self.channel_order, str) or self.channel_order not in CHANNEL_ORDERS:
            raise refuse("channel_order", f"one of {', '.join(CHANNEL_ORDERS)}")
        if not _is_int(self.camera) or self.camera < 0:
            raise refuse("camera", f"an integer >= 0 (a MuJoCo camera id; cody renders {CODY_CAMERA})")

    @property
    def observation(self) -> ObservationSpec:
        """The observations it takes."""
        return ObservationSpec(self.frame_stack, self.image_size, self.input, self.channel_order, self.camera)

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        """(3 * frame_stack, image_size, image_size): the input of one observation."""
        return self.observation.obs_shape


def _is_int(value: Any) -> bool:
    """An integer, not a bool (JSON's ``true`` reads as Python's True, an int)."""
    return isinstance(value, int) and not isinstance(value, bool)


# the sidecar ------------------------------------------------------------------------------------
def sidecar_of(path: str | os.PathLike) -> Path:
    """The sidecar of a network file: ``enc.pt`` / ``enc.pt2`` -> ``enc.json`` (a .json is its own)."""
    path = Path(path)
    return path if path.suffix == ".json" else path.with_suffix(".json")


class Sidecar(dict):
    """A sidecar's JSON object, and ``digest``: the SHA-256 of the bytes it was parsed from."""

    def __init__(self, data: dict[str, Any], digest: str) -> None:
        super().__init__(data)
        self.digest = digest


def _load_sidecar(side: Path) -> Sidecar:
    """The JSON object of the file ``side``, read once.

    Raises:
        CheckpointError: one line naming the file: unreadable, empty, not JSON, not an object.
    """
    try:
        raw = side.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{side}: not a readable external-encoder sidecar ({exc.strerror or exc})") from None
    return Sidecar(parse_json_object(side, raw, CheckpointError), bytes_digest(raw))


def read_sidecar(path: str | os.PathLike) -> Sidecar | None:
    """``path``'s sidecar when it exists and is an external-encoder sidecar; None when there is
    none, or when the JSON beside a network file is not a sidecar.

    Raises:
        CheckpointError: a sidecar that is empty or not a JSON object, or a .json named itself
            that is not an external-encoder sidecar.
    """
    side = sidecar_of(path)
    if not side.is_file():
        return None
    data = _load_sidecar(side)
    if data.get("format") == FORMAT:
        return data
    if Path(path).suffix == ".json":
        raise CheckpointError(f"{side}: not an external-encoder sidecar (its 'format' is "
                              f"{json.dumps(data.get('format'))}, a sidecar's is {json.dumps(FORMAT)})")
    return None


def network_format(sidecar: dict[str, Any]) -> str:
    """The network format a sidecar names (version 1 sidecars name none: TorchScript)."""
    return str(sidecar.get("network", "torchscript"))


def _beside(side: Path, name: Any) -> str:
    """``name`` when it names a file in the sidecar's own folder (a plain file name), else refuse.

    Raises:
        CheckpointError: a name with a folder in it (``../x``, ``sub/x``), an absolute path, or not a name.
    """
    if not isinstance(name, str) or not name or name in (".", "..") or "/" in name or "\\" in name \
            or Path(name).is_absolute():
        raise CheckpointError(f"{side}: its 'file' {name!r} is not a file beside the sidecar; a sidecar may only "
                              f"name a network file in its own folder, by its plain name (e.g. {side.stem}.pt2)")
    return name


def read_spec(path: str | os.PathLike, data: dict[str, Any] | None = None) -> tuple[ExternalSpec, Path]:
    """The sidecar's spec and the network file it names (``data``: the sidecar's JSON, if read).

    Every field's type and value is checked here, when the sidecar is read.

    Raises:
        CheckpointError: an unreadable or malformed sidecar, a newer format, a network file that
            is not beside it (a path that leaves its folder) or is missing, a missing field, or a
            field of another type or value than allowed (one line naming the file, the field, the
            value and what is allowed).
    """
    side = sidecar_of(path)
    if data is None:
        data = _load_sidecar(side)
    if data.get("format") != FORMAT:
        raise CheckpointError(f"{side}: not an external-encoder sidecar (format {json.dumps(data.get('format'))})")
    version = data.get("format_version", 0)
    if not _is_int(version):
        raise CheckpointError(f"{side}: external encoder format_version must be an integer, got {json.dumps(version)}")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{side}: format version {version} is newer than this cody_tools reads")
    fmt = data.get("network", "torchscript")
    if not isinstance(fmt, str) or fmt not in NETWORKS:
        raise CheckpointError(f"{side}: external encoder network must be one of {', '.join(NETWORKS)}, "
                              f"got {json.dumps(fmt)}")
    required = [f.name for f in fields(ExternalSpec) if f.default is MISSING]
    missing = [name for name in required if name not in data]
    if missing:
        raise CheckpointError(f"{side}: lacks the field(s) {', '.join(missing)} (a sidecar needs "
                              f"{', '.join(required)})")
    net = side.parent / _beside(side, data.get("file", side.with_suffix(NETWORKS[fmt]).name))
    if not net.is_file():
        raise CheckpointError(f"{side}: its network file {net} does not exist (export writes both; copy both)")
    spec = ExternalSpec(**{f.name: data[f.name] for f in fields(ExternalSpec) if f.name in data})
    try:
        spec.validate(spell=json.dumps)
    except UsageError as exc:
        raise CheckpointError(f"{side}: {exc}") from None
    return spec, net


def external_digest(path: str | os.PathLike) -> str:
    """Digest of an external encoder: its sidecar (how inputs are adapted) and the network it names."""
    return file_digest(sidecar_of(path)) + file_digest(read_spec(path)[1])


# observations -----------------------------------------------------------------------------------
def adapt_obs(obs: torch.Tensor, spec: ObservationSpec | ExternalSpec, where: str | os.PathLike) -> torch.Tensor:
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


def _example(spec: ExternalSpec, n: int = 2) -> torch.Tensor:
    """A check input, drawn from a generator of its own (the global one stays where it was)."""
    shape, gen = (n, *spec.obs_shape), torch.Generator().manual_seed(0)
    if spec.input == "uint8":
        return torch.randint(0, 256, shape, dtype=torch.uint8, generator=gen)
    return torch.rand(shape, generator=gen)


def _check_output(out: Any, spec: ExternalSpec, n: int, where: str) -> None:
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (n, spec.latent_dim):
        got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise CheckpointError(f"{where}: the encoder returns {got} for {n} observations of shape "
                              f"{spec.obs_shape}, its sidecar says ({n}, {spec.latent_dim})")


class AdaptedEncoder(nn.Module):
    """An external network behind its input adapter: cody observations in, latents out.

    What the trainer holds in place of a ``PixelEncoder`` when a transfer runs on an external
    encoder; it is always frozen (no gradient, eval mode). A checkpoint names it rather than
    stores it (``checkpoint_arch``: its sidecar and digest), so a policy trained on it can find
    and check it again.
    """

    def __init__(self, module: nn.Module, spec: ExternalSpec, sidecar: Path, digest: str) -> None:
        super().__init__()
        self.net = module.eval()
        for param in self.net.parameters():  # ScriptModules lack requires_grad_
            param.requires_grad_(False)
        self.spec = spec
        self.sidecar = Path(sidecar).resolve()
        self.digest = digest
        self.obs_shape = spec.obs_shape
        self.latent_dim = spec.latent_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(adapt_obs(obs, self.spec, self.sidecar)).float()

    def checkpoint_arch(self) -> dict[str, Any]:
        """What policy.pt records of it: a reference to its files, not its weights."""
        return {"type": "external", "obs_shape": list(self.obs_shape), "latent_dim": int(self.latent_dim),
                "sidecar": str(self.sidecar), "digest": self.digest}


# the two sources ----------------------------------------------------------------------------------
class SidecarSource:
    """An external encoder, loaded and checked: an ``EncoderSource`` (see cody_tools.encoders).

    ``encode`` takes cody's observations (uint8, (N, 3k, H, W), RGB) and adapts them: the
    newest ``frame_stack`` frames, resized to ``image_size``, channels reordered, scaled.
    Subclasses say how the network file's bytes are loaded. ``digest`` is that of the
    sidecar's bytes and the network's bytes it loaded (both decide the latents).
    """

    kind = ""
    label = ""
    pixels = True        # it encodes frames
    adapts = True        # it takes cody's frames at any size and at least its frame stack
    trainable = False    # frozen only: its weights are not cody's to fine-tune

    def __init__(self, path: str | os.PathLike, sidecar: dict[str, Any] | None = None) -> None:
        self.path = sidecar_of(path)            # the sidecar
        sidecar = sidecar if sidecar is not None else _load_sidecar(self.path)
        self.sidecar_spec, self.network = read_spec(self.path, sidecar)
        side_digest = getattr(sidecar, "digest", None) or file_digest(self.path)  # a plain dict: the file's
        try:
            raw = self.network.read_bytes()
        except OSError as exc:
            raise CheckpointError(f"{self.network}: cannot be read ({exc.strerror or exc})") from None
        self.digest = side_digest + bytes_digest(raw)
        s = self.sidecar_spec
        self.spec = s.observation
        self.task = get_task(s.task).name
        self.latent_dim = s.latent_dim
        self.name = self.path.stem              # tables: the file's stem (drq for drq.json)
        self.title = f"{s.name} (external)"     # legends and the browser's dropdown
        self.device = torch.device("cpu")
        self.encoder = self._checked(self._load_network(self.network, raw))
        task = get_task(s.task)
        self.meta: dict[str, Any] = {
            "task": task.name, "method": f"external:{s.name}", "env_step": None,
            "latent_dim": s.latent_dim, "obs_shape": list(s.obs_shape),
            "config": {"frame_stack": s.frame_stack, "image_size": s.image_size,
                       "action_repeat": task.action_repeat, "episode_length": 1000},
        }

    def _load_network(self, net: Path, raw: bytes) -> nn.Module:
        """The network in ``raw``, the bytes of the file ``net``."""
        raise NotImplementedError

    def _checked(self, module: nn.Module) -> nn.Module:
        """``module`` in eval mode, once run on a batch of the declared shape and its output checked."""
        module.eval()
        spec = self.sidecar_spec
        with torch.no_grad():
            try:
                out = module(_example(spec))
            except Exception as exc:  # noqa: BLE001
                raise CheckpointError(f"{self.network}: the encoder fails on input of shape (2, "
                                      f"{', '.join(map(str, spec.obs_shape))}) {spec.input}: "
                                      f"{str(exc).splitlines()[0][:160]}") from None
        _check_output(out, spec, 2, str(self.network))
        return module

    def adapt(self, obs: torch.Tensor) -> torch.Tensor:
        """cody observations (N, 3k, H, W) uint8 -> the encoder's input convention."""
        return adapt_obs(obs, self.spec, self.path)

    @torch.no_grad()
    def encode(self, obs: np.ndarray | torch.Tensor, batch_size: int = 256) -> np.ndarray:
        """Latents of stacked cody observations: (N, 3k, H, W) uint8 -> float32 (N, latent_dim)."""
        obs_t = torch.as_tensor(obs)
        if obs_t.ndim != 4:
            raise ValueError(f"expected observations of shape (N, 3k, H, W), got {tuple(obs_t.shape)}")
        out = [self.encoder(self.adapt(obs_t[i:i + batch_size])).float()
               for i in range(0, obs_t.shape[0], batch_size)]
        if not out:
            return np.zeros((0, self.latent_dim), dtype=np.float32)
        return torch.cat(out).numpy()

    def training_module(self) -> AdaptedEncoder:
        """The network with its input adapter as one frozen module, for training heads on it."""
        return AdaptedEncoder(self.encoder, self.sidecar_spec, self.path, self.digest)

    def dynamics(self) -> None:
        """An external encoder brings no transition model."""
        return None

    def describe(self) -> list[tuple[str, str]]:
        """(field, value) lines for `cody inspect`."""
        s = self.sidecar_spec
        observation = (f"{' x '.join(map(str, s.obs_shape))} "
                       f"{'uint8 0-255' if s.input == 'uint8' else 'float32 0-1'}, {s.frame_stack} stacked RGB frames")
        return [("kind", f"external encoder ({self.label} + JSON sidecar)"), ("name", s.name), ("task", s.task),
                ("observation", observation), ("channel order", s.channel_order), ("camera", str(s.camera)),
                ("latent size", str(s.latent_dim)), ("source", s.source or "(not given)"),
                ("files", f"{self.path}, {self.network}")]


class TorchScriptSource(SidecarSource):
    """NAME.pt (``torch.jit.save``) + NAME.json. TorchScript is deprecated upstream (torch 2.13)."""

    kind = "torchscript"
    label = "TorchScript"

    def _load_network(self, net: Path, raw: bytes) -> nn.Module:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return torch.jit.load(io.BytesIO(raw), map_location="cpu")
        except Exception:  # noqa: BLE001 - any failure means the same thing to the user
            raise CheckpointError(f"{net}: not a TorchScript file (export it with "
                                  "cody_tools.external.export_encoder, or torch.jit.save)") from None


class ProgramModule(nn.Module):
    """An exported program's module. Its graph was captured in eval mode and has no train/eval
    switch (torch refuses ``eval()`` on it), so this wrapper keeps the flag and passes none down."""

    def __init__(self, program: torch.export.ExportedProgram) -> None:
        super().__init__()
        self.program = program.module()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.program(obs)

    def train(self, mode: bool = True) -> "ProgramModule":
        self.training = mode
        return self


class ExportSource(SidecarSource):
    """NAME.pt2 (``torch.export.save``) + NAME.json, read by ``read_program``."""

    kind = "export"
    label = "torch.export"

    def _load_network(self, net: Path, raw: bytes) -> nn.Module:
        return ProgramModule(read_program(net, raw))


SOURCES = {cls.kind: cls for cls in (TorchScriptSource, ExportSource)}


def load_external(path: str | os.PathLike) -> SidecarSource:
    """Load an external encoder from its sidecar or its network file, and check it.

    Raises:
        CheckpointError: see ``read_spec``; a network file its format cannot read; an output
            whose shape disagrees with the sidecar.
    """
    data = read_sidecar(path)
    if data is None:
        read_spec(path)  # raises the reason
    fmt = network_format(data)
    if fmt not in SOURCES:
        read_spec(path, data)  # raises the reason
    return SOURCES[fmt](path, data)


# reading a .pt2 without unpickling ------------------------------------------------------------------
# members of a torch.export.save archive (below its root folder) that hold JSON or raw tensor bytes
_PT2_MEMBER = re.compile(r"archive_format|archive_version|byteorder|\.data/version|\.data/serialization_id"
                         r"|models/model\.json|data/weights/model_weights_config\.json|data/weights/weight_\d+"
                         r"|data/constants/model_constants_config\.json|data/constants/tensor_\d+"
                         r"|data/sample_inputs/model\.pt|extra/[\w.-]+")
_PAYLOADS = (("data/weights/model_weights_config.json", "weight_"),
             ("data/constants/model_constants_config.json", "tensor_"))
# graph targets: registered operators (torch.ops.aten.conv2d.default, ...) and operator.getitem
_TARGET = re.compile(r"torch\.ops\.\w+\.\w+(\.\w+)?|_operator\.getitem")
# symbolic shapes are parsed by sympy (which evaluates): symbols, numbers, arithmetic, these names
_SYMPY_NAMES = {"Symbol", "Integer", "positive", "integer", "nonnegative", "real", "True", "False", "oo",
                "Max", "Min", "Mod", "FloorDiv", "CeilToInt", "FloorToInt", "TruncToInt", "CleanDiv",
                "IntTrueDiv", "PythonMod", "Abs", "Eq", "Ne", "Lt", "Le", "Gt", "Ge", "And", "Or", "Not"}
_SYMPY_CHARS = re.compile(r"[\w\s+\-*/%(),=.<>!']*")


def _refuse(path: Path, why: str) -> CheckpointError:
    return CheckpointError(f"{path}: refused to load: {why}; cody_tools reads .pt2 files of plain tensors "
                           "and ATen operators (write them with export_encoder(..., format='export'))")


def _safe_expr(text: str) -> bool:
    if not _SYMPY_CHARS.fullmatch(text):
        return False
    stripped = re.sub(r"'[a-z]\d+'", "", text)
    if "'" in stripped:
        return False
    names = re.findall(r"[A-Za-z_]\w*", stripped)
    return all(n in _SYMPY_NAMES or re.fullmatch(r"[a-z]\d+", n) for n in names)


def _check_graph(path: Path, model: dict[str, Any]) -> None:
    """Refuse a serialized program with guard code (run as Python), a call target that is not
    a registered operator, or a symbolic expression that is not plain arithmetic."""
    if model.get("guards_code"):
        raise _refuse(path, "it holds guard code, which torch would run as Python")
    exprs = list(model.get("range_constraints", {}))

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "target" and isinstance(value, str) and not _TARGET.fullmatch(value):
                    raise _refuse(path, f"its graph calls {value[:80]!r}, not a registered operator")
                if key == "expr_str" and isinstance(value, str):
                    exprs.append(value)
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(model.get("graph_module", {}))
    bad = next((e for e in exprs if not _safe_expr(str(e))), None)
    if bad is not None:
        raise _refuse(path, f"its shape expression {str(bad)[:80]!r} is not plain arithmetic")


def read_program(path: str | os.PathLike, data: bytes | None = None) -> torch.export.ExportedProgram:
    """Load a ``torch.export.save`` archive without unpickling anything.

    ``torch.export.load`` unpickles where an archive asks it to: payloads marked
    ``use_pickle``, custom and opaque objects, legacy weight files, example inputs that the
    safe unpickler refuses (it falls back to the full one), and it runs guard code and
    resolves graph targets as Python attributes. So the file is read into memory once and
    checked there: every member is one of a plain archive's (JSON, raw tensor bytes), no payload
    is pickled, the example inputs load with ``weights_only=True``, and the graph holds no guard
    code, calls only registered operators and has plain shape expressions. Those same bytes are
    then handed to ``torch.export.load``: it finds nothing to unpickle. ``data``: the file's
    bytes, when already read.

    Raises:
        CheckpointError: one line naming what was refused, or a file that is no archive.
    """
    path = Path(path)
    data = path.read_bytes() if data is None else data
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        names = archive.namelist()
    except zipfile.BadZipFile:
        raise CheckpointError(f"{path}: not a torch.export archive (export it with cody_tools.external."
                              "export_encoder(..., format='export'), or torch.export.save)") from None
    roots = {n.split("/", 1)[0] for n in names}
    if len(roots) != 1 or any("/" not in n for n in names):
        raise _refuse(path, "its members do not share one root folder, as torch.export.save writes them")
    root = roots.pop() + "/"
    members = {n[len(root):]: n for n in names if not n.endswith("/")}
    unknown = sorted(m for m in members if not _PT2_MEMBER.fullmatch(m))
    if unknown:
        raise _refuse(path, f"it holds {unknown[0]!r}, which could run code (pickled objects, compiled kernels)")
    for needed in ("archive_version", "models/model.json", "data/weights/model_weights_config.json"):
        if needed not in members:
            raise _refuse(path, f"it lacks {needed!r}")

    def parsed(member: str) -> dict[str, Any]:
        try:
            value = json.loads(archive.read(members[member]))
        except ValueError as exc:
            raise _refuse(path, f"its {member} does not parse ({str(exc)[:80]})") from None
        if not isinstance(value, dict):
            raise _refuse(path, f"its {member} is not a JSON object")
        return value

    for config, prefix in _PAYLOADS:
        entries = parsed(config).get("config", {}) if config in members else {}
        for fqn, entry in entries.items():
            if not isinstance(entry, dict) or entry.get("use_pickle") or \
                    not re.fullmatch(rf"{prefix}\d+", str(entry.get("path_name"))):
                raise _refuse(path, f"its tensor {fqn!r} is stored as a pickle")
    model = parsed("models/model.json")
    _check_graph(path, model)
    sample = archive.read(members["data/sample_inputs/model.pt"]) if "data/sample_inputs/model.pt" in members else b""
    if sample:
        try:
            torch.load(io.BytesIO(sample), map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001 - torch would retry with the full unpickler
            raise _refuse(path, "its example inputs hold pickled objects") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.export.load(io.BytesIO(data))
    except Exception as exc:  # noqa: BLE001
        raise CheckpointError(f"{path}: torch.export cannot load it ({str(exc).splitlines()[0][:160]})") from None


# writing ----------------------------------------------------------------------------------------
def _write_program(module: nn.Module, x: torch.Tensor, path: Path) -> None:
    """``torch.export`` ``module`` with a dynamic batch size and save it, without example inputs."""
    batch = torch.export.Dim("batch", min=1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            program = torch.export.export(module, (x,), dynamic_shapes=({0: batch},), strict=False)
    except Exception as exc:  # noqa: BLE001
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"export_encoder: torch.export cannot capture the module ({first}); "
                         "format='torchscript' traces it instead") from None
    program._example_inputs = None  # nothing to unpickle on loading; the sidecar states the input
    buf = io.BytesIO()
    torch.export.save(program, buf)
    atomic_write_bytes(path, buf.getvalue())


def export_encoder(module: nn.Module, example_obs: torch.Tensor | np.ndarray, meta: dict[str, Any],
                   path: str | os.PathLike, format: str | None = None) -> Path:
    """Write ``module`` as a network file at ``path`` and its sidecar beside it.

    Args:
        module: the encoder; it maps a batch (N, 3 * frame_stack, H, W) in the input convention
            of ``meta`` to latents (N, latent_dim). It is captured in eval mode.
        example_obs: a batch of at least 2 observations in that convention (tracing input).
        meta: the ``ExternalSpec`` fields (name, task, frame_stack, image_size, latent_dim, and
            optionally input, channel_order, camera, source).
        path: where the network goes: ``.pt2`` for ``export``, ``.pt`` for ``torchscript``; the
            sidecar is ``path`` with ``.json``.
        format: ``export`` (``torch.export``, recommended) or ``torchscript`` (``torch.jit.trace``,
            deprecated upstream); None: the one ``path``'s suffix names.

    Returns:
        The sidecar's path (what the tools take; the network's path works too).

    Raises:
        UsageError: a bad meta field, format or suffix, an example that does not fit, or a
            module torch.export cannot capture.
        CheckpointError: the module's output disagrees with ``latent_dim``.
    """
    path = Path(path)
    by_suffix = {suffix: name for name, suffix in NETWORKS.items()}
    fmt = format if format is not None else by_suffix.get(path.suffix)
    if fmt not in NETWORKS:
        raise UsageError(f"export_encoder format must be one of {', '.join(NETWORKS)}, got {format!r}"
                         if format is not None else
                         f"external encoder path must end in .pt2 (export) or .pt (torchscript), got {path}")
    if path.suffix != NETWORKS[fmt]:
        raise UsageError(f"format {fmt}: the network's path must end in {NETWORKS[fmt]}, got {path}")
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
        if fmt == "torchscript":
            with warnings.catch_warnings():  # TorchScript is deprecated upstream, still loadable everywhere
                warnings.simplefilter("ignore")
                traced = torch.jit.trace(module, x)
                atomic_write(path, lambda tmp: torch.jit.save(traced, str(tmp)))
    if fmt == "export":
        _write_program(module, x, path)
    version = {"format_version": 1} if fmt == "torchscript" else {"format_version": 2, "network": fmt}
    side = {"format": FORMAT, **version, "file": path.name, **asdict(spec)}
    written = atomic_write_text(sidecar_of(path), json.dumps(side, indent=2) + "\n")
    if fmt == "export":
        load_external(written)  # what it wrote, the reader takes (or it says why not)
    return written
