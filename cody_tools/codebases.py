"""Encoders from the field's own codebases, read from the files they save: Pytorch-CoDy, CURL, SAC-AE.

Each of these codebases saves bare state_dicts per step (``actor_<step>.pt``,
``critic_<step>.pt``, and its own extras: ``cody_<step>.pt`` and ``critic_encoder_<step>.pt``,
``curl_<step>.pt``, ``decoder_<step>.pt``) whose pixel encoder has cody's shape: convolutions
(3x3, strides 2,1,1,1, ReLU), Linear, LayerNorm, then tanh (SAC-AE) or nothing (CURL,
Pytorch-CoDy). This module recognises such a folder by its file names and keys, loads the files
with ``torch.load(..., weights_only=True)`` and hands their weights to ``codebase_weights``,
which maps their keys onto cody's ``PixelEncoder`` and reads the frame stack, image size,
filters and latent size off the weights.

What the files do not hold (the task, the action repeat, overrides of the codebase's
activation and observation) is given once and written down in a *source file*,
``cody_tools-source-<task>-step<N>[-<options>].json``: beside theirs when their folder takes new
files, else in a per-user cache (``cache_folder``: ``$XDG_CACHE_HOME/cody_tools/sources/<name>-<digest
of the folder's path>/``), where it also records the folder. It names their files by plain name and
holds what was given. Every tool then takes that file like any other encoder, so worker
processes, caches, transfer runs and the policies they write find the same source again
(``cody_tools.encoders`` registers the kind). ``prepare`` writes it; ``with_sources`` does that
for the paths of a tool's config.
"""

from __future__ import annotations

import io
import json
import os
import pickletools
import re
import warnings
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .checkpoints import LoadedPolicy
from .codebase_options import parse_options
from .codebase_weights import DOCS, CodebaseEncoder, Shapes, build_encoder, encoder_weights, read_shapes
from .envs import CODY_CAMERA, ObservationSpec, get_task
from .errors import CheckpointError, CheckpointWarning, UsageError
from .fileio import atomic_write_text, bytes_digest, parse_json_object
from .networks import Actor, ActionEncoder, TransitionModel

FORMAT = "cody_tools.codebase_source"
FORMAT_VERSION = 1
SOURCE_PREFIX = "cody_tools-source-"
ACTIVATIONS = ("none", "tanh")
LOG_STD_BOUNDS = (-10.0, 2.0)   # all three codebases' actor defaults


@dataclass(frozen=True)
class Codebase:
    """One codebase: the files it saves and what its encoder and observations are.

    Attributes:
        name: its registry name (``curl``).
        title: its name in words.
        repo: where it lives.
        signature: the file (``<signature>_<step>.pt``) only this codebase writes beside its critic.
        encoder_files: the files that hold the critic's encoder, with the key prefix of its
            weights there, in order of preference.
        activation: what follows the LayerNorm (``none`` or ``tanh``).
        render_size: the side its environment rendered.
        crop: the side of the centre crop its encoder was fed at evaluation (= render_size: none).
    """

    name: str
    title: str
    repo: str
    signature: str
    encoder_files: tuple[tuple[str, str], ...]
    activation: str
    render_size: int
    crop: int


CODEBASES: dict[str, Codebase] = {c.name: c for c in (
    Codebase("pytorch-cody", "Pytorch-CoDy", "github.com/BangYou01/Pytorch-CoDy", "cody",
             (("critic_encoder", ""), ("critic", "encoder.")), "none", 84, 84),
    Codebase("curl", "CURL", "github.com/MishaLaskin/curl", "curl", (("critic", "encoder."),), "none", 100, 84),
    Codebase("sac-ae", "SAC-AE", "github.com/denisyarats/pytorch_sac_ae", "decoder",
             (("critic", "encoder."),), "tanh", 84, 84),
)}
_STEP_FILE = re.compile(
    r"(actor|critic|critic_encoder|critic_target_encoder|actor_encoder|cody|curl|decoder)_(\d+)\.pt")
# the keys each signature file must hold (a few, to tell it from another layout)
_SIGNATURE_KEYS = {"cody": ("W1", "W2", "transition_model.net.0.weight"), "curl": ("W", "encoder.fc.weight"),
                   "decoder": ("fc.weight", "deconvs.0.weight")}


@dataclass(frozen=True)
class Options:
    """What a source file records beyond the files: given, or the codebase's defaults.

    Attributes:
        task: the task it was trained on (not in the files).
        step: the step of the files.
        activation: after the LayerNorm: ``none`` or ``tanh`` (default: the codebase's).
        render_size: the side rollouts render (default: the codebase's).
        crop: the side of the centre crop fed to the encoder (default: the codebase's).
        action_repeat: env steps per agent step (default: the task's in cody's registry).
    """

    task: str
    step: int
    activation: str
    render_size: int
    crop: int
    action_repeat: int


# finding the files -------------------------------------------------------------------------------
def step_files(folder: Path) -> dict[str, dict[int, Path]]:
    """``{prefix: {step: path}}`` of the files named ``<prefix>_<step>.pt`` in ``folder``."""
    found: dict[str, dict[int, Path]] = {}
    for p in folder.iterdir() if folder.is_dir() else ():
        m = _STEP_FILE.fullmatch(p.name)
        if m and p.is_file():
            found.setdefault(m[1], {})[int(m[2])] = p
    return found


def is_source_file(path: Path) -> bool:
    """Whether ``path`` is a source file this module wrote (by name and format)."""
    if path.suffix != ".json" or not path.name.startswith(SOURCE_PREFIX) or not path.is_file():
        return False
    try:
        return json.loads(path.read_text()).get("format") == FORMAT
    except (OSError, ValueError, AttributeError):
        return False


def claims(path: str | os.PathLike) -> bool:
    """Whether ``path`` is one of these codebases' folders or critic files, or a source file."""
    path = Path(path)
    if path.is_dir():
        files = step_files(path)
        return not (path / "encoder.pt").exists() and bool(files.get("critic") or files.get("critic_encoder"))
    m = _STEP_FILE.fullmatch(path.name)
    return bool(m and m[1] in ("critic", "critic_encoder")) or is_source_file(path)


def _load_state_dict(path: Path) -> tuple[dict[str, torch.Tensor], bytes]:
    """The state_dict in ``path`` (read once, ``weights_only=True``) and the bytes it came from."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        data = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - the safe unpickler refuses objects
        names, said = foreign_globals(raw), str(exc).strip()
        why = f"it pickles Python objects ({', '.join(names[:4])})" if names else \
            f"torch cannot read it ({said.splitlines()[0][:120] if said else type(exc).__name__})"
        raise CheckpointError(f"{path}: refused: {why}; cody_tools reads plain state_dicts only, never unpickles "
                              f"(export the encoder instead: {DOCS})") from None
    if not isinstance(data, dict) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise CheckpointError(f"{path}: not a state_dict of tensors (a {type(data).__name__}); export the "
                              f"encoder instead ({DOCS})")
    return data, raw


def foreign_globals(raw: bytes) -> list[str]:
    """The Python globals a torch.save archive's pickle names outside torch and the standard
    containers (``drqv2.DrQV2Agent``), read with ``pickletools`` (nothing is unpickled)."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(raw))
        member = next(n for n in archive.namelist() if n.endswith("data.pkl"))
        ops = list(pickletools.genops(archive.read(member)))
    except Exception:  # noqa: BLE001 - not an archive, or not a pickle: nothing named
        return []
    names, strings = [], []
    for op, arg, _ in ops:
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE"):
            strings.append(str(arg))
        if op.name == "GLOBAL":
            names.append(str(arg).replace(" ", "."))
        elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
            names.append(f"{strings[-2]}.{strings[-1]}")
    plain = ("torch.", "collections.OrderedDict", "builtins.", "_codecs.")
    return sorted({n for n in names if not n.startswith(plain)})


def refuse_foreign(path: Path) -> None:
    """Refuse a DrQ-v2 ``snapshot.pt`` (or any pickled agent) in one line naming what it pickles.

    Raises:
        CheckpointError: when ``path`` is a torch archive that pickles objects outside torch.
    """
    try:
        with path.open("rb") as f:
            if f.read(4) != b"PK\x03\x04":
                return
        raw = path.read_bytes()
    except OSError:
        return
    names = foreign_globals(raw)
    if names:
        what = "a DrQ-v2 snapshot" if any(n.startswith("drqv2") for n in names) or path.name == "snapshot.pt" \
            else "a pickled object file"
        raise CheckpointError(f"{path}: {what}: it pickles whole Python objects ({', '.join(names[:4])}), which "
                              f"cody_tools never unpickles; export its encoder once from its own code ({DOCS})")


def detect(folder: Path, step: int | None = None) -> tuple[Codebase | None, int, dict[str, Path]]:
    """The codebase that wrote ``folder`` (None: its critic files alone do not say), the step
    (the latest unless ``step``) and that step's files by prefix.

    Raises:
        UsageError: a ``step`` with no files (the message lists the steps found).
        CheckpointError: no critic files at all.
    """
    files = step_files(folder)
    steps = sorted(set(files.get("critic", {})) | set(files.get("critic_encoder", {})))
    if not steps:
        raise CheckpointError(f"{folder}: holds no critic_<step>.pt or critic_encoder_<step>.pt "
                              f"(not a Pytorch-CoDy, CURL or SAC-AE model folder; see {DOCS})")
    if step is None:
        step = steps[-1]
        if len(steps) > 1:
            warnings.warn(f"{folder}: steps {_steps_words(steps)} found, using the latest, {step} (--step N for "
                          "another)", CheckpointWarning, stacklevel=3)
    elif step not in steps:
        raise UsageError(f"{folder}: no files of step {step}; the steps found: {_steps_words(steps)}")
    at = {prefix: by_step[step] for prefix, by_step in files.items() if step in by_step}
    found = [c for c in CODEBASES.values() if c.signature in at]
    return (found[0] if len(found) == 1 else None), step, at


def _steps_words(steps: list[int]) -> str:
    return ", ".join(map(str, steps)) if len(steps) <= 12 else \
        f"{', '.join(map(str, steps[:5]))}, ..., {', '.join(map(str, steps[-5:]))} ({len(steps)} in all)"


# source files ------------------------------------------------------------------------------------
def _check_options(codebase: Codebase, shapes: Shapes, activation: str, render_size: int, crop: int,
                   where: Path) -> None:
    if activation not in ACTIVATIONS:
        raise UsageError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
    if crop != shapes.image_size:
        raise UsageError(f"{where}: crop {crop} does not fit its encoder, whose weights take {shapes.image_size} px")
    if render_size < crop:
        raise UsageError(f"{where}: render size {render_size} is smaller than the crop {crop}")


def prepare(path: str | os.PathLike, *, task: str | None, step: int | None = None, codebase: str | None = None,
            activation: str | None = None, render_size: int | None = None, crop: int | None = None,
            action_repeat: int | None = None, option: str = "--task") -> Path:
    """Write (or find) the source file of a codebase folder or critic file, and return its path.

    Args:
        path: a Pytorch-CoDy, CURL or SAC-AE model folder, one of its ``critic_<step>.pt`` /
            ``critic_encoder_<step>.pt``, or a source file (returned as it is, when nothing is given).
        task: the task it was trained on (required: the files do not say).
        step: the step (default: the latest; a file names its own).
        codebase: which codebase wrote it, when its files do not say (critic and actor alone).
        activation, render_size, crop, action_repeat: overrides of the codebase's (and the task's).
        option: how messages name the task option (``--task``, ``--src``).

    Raises:
        UsageError: no task, an unknown codebase, a step not found, overrides that do not fit.
        CheckpointError: files that are not one of these codebases' (one line, naming the keys).
    """
    path = Path(path)
    given = dict(step=step, codebase=codebase, activation=activation, render_size=render_size, crop=crop,
                 action_repeat=action_repeat)
    if is_source_file(path):
        if task is None and all(v is None for v in given.values()):
            return path
        path = model_folder(path, read_source_file(path)[0])
    folder = path if path.is_dir() else path.parent
    if not path.is_dir():
        m = _STEP_FILE.fullmatch(path.name)
        if step is not None and m and int(m[2]) != step:
            raise UsageError(f"{path} is step {m[2]}; --step {step} names another (give the folder to choose)")
        step = int(m[2]) if m else step
    if task is None:
        raise UsageError(f"{path}: its files do not record the task; give {option} (e.g. {option} cartpole-swingup)")
    task = get_task(task).name
    found, step, files = detect(folder, step)
    cb = _codebase(found, codebase, folder, files)
    prefix, enc_file = _encoder_file(cb, files, folder)
    theirs = encoder_weights(_load_state_dict(enc_file)[0], prefix, enc_file)
    shapes = read_shapes(theirs, enc_file)
    act = activation or cb.activation
    crop_ = crop or shapes.image_size   # the side its weights take
    render = render_size or round(crop_ * cb.render_size / cb.crop)   # CURL: 100 for 84
    _check_options(cb, shapes, act, render, crop_, enc_file)
    opts = Options(task, step, act, render, crop_, action_repeat or get_task(task).action_repeat)
    data = {"format": FORMAT, "format_version": FORMAT_VERSION, "codebase": cb.name,
            "files": {"encoder": enc_file.name, "actor": files["actor"].name if "actor" in files else None,
                      "dynamics": files["cody"].name if "cody" in files else None},
            **{k: getattr(opts, k) for k in ("task", "step", "activation", "render_size", "crop", "action_repeat")},
            "camera": CODY_CAMERA,
            "given": {k: v for k, v in dict(task=task, **given).items() if v is not None}}
    text = json.dumps(data, indent=2) + "\n"
    tail = "" if all(given[k] is None for k in ("activation", "render_size", "crop", "action_repeat", "codebase")) \
        else "-" + bytes_digest(text.encode())[:8]
    return write_source(folder, f"{SOURCE_PREFIX}{task}-step{step}{tail}.json", data)


# where a source file goes ------------------------------------------------------------------------
def cache_root() -> Path:
    """The per-user folder of source files for read-only model folders:
    ``$XDG_CACHE_HOME/cody_tools/sources`` (an absolute ``XDG_CACHE_HOME`` only, as the XDG spec
    asks), else ``~/.cache/cody_tools/sources``."""
    base = os.environ.get("XDG_CACHE_HOME", "")
    return (Path(base) if os.path.isabs(base) else Path.home() / ".cache") / "cody_tools" / "sources"


def cache_folder(folder: Path) -> Path:
    """The cache's folder for one model folder: its name and a digest of its resolved path, so
    that two folders (of one name, on two disks) never share one."""
    real = folder.resolve()
    name = re.sub(r"[^A-Za-z0-9._-]", "_", real.name)[:64] or "root"
    return cache_root() / f"{name}-{bytes_digest(str(real).encode())[:20]}"


def writable(folder: Path) -> bool:
    """Whether new files can be made in ``folder`` (``os.access``: also false on a read-only mount)."""
    return os.access(folder, os.W_OK | os.X_OK)


def write_source(folder: Path, name: str, data: dict[str, Any]) -> Path:
    """The source file ``name`` of the model folder ``folder``, holding ``data``; written (atomically)
    when it is not there yet. It goes beside their files when the folder takes new files, else into
    the per-user cache (``cache_folder``), where it also records the folder's resolved path.
    A new file is said in one line (a CheckpointWarning)."""
    text = json.dumps(data, indent=2) + "\n"
    beside = folder / name
    if beside.is_file() and beside.read_text() == text:
        return beside
    if writable(folder):
        try:
            atomic_write_text(beside, text)
        except OSError:
            pass   # a folder that said it takes files and does not: the cache
        else:
            warnings.warn(f"{folder}: recorded the task and step given for its files beside them, in {name}",
                          CheckpointWarning, stacklevel=4)
            return beside
    cached = cache_folder(folder) / name
    text = json.dumps({**data, "folder": str(folder.resolve())}, indent=2) + "\n"
    if cached.is_file() and cached.read_text() == text:
        return cached
    try:
        atomic_write_text(cached, text)
    except OSError as exc:
        raise UsageError(f"{folder} is read-only and the cache {cached.parent} cannot be written "
                         f"({exc.strerror or exc}); set XDG_CACHE_HOME to a writable folder") from None
    warnings.warn(f"{folder}: read-only, so the task and step given for its files are recorded in {cached} "
                  "(and the tools' rollout cache and default outputs go beside it)", CheckpointWarning, stacklevel=4)
    return cached


def model_folder(source: Path, data: dict[str, Any]) -> Path:
    """The model folder whose files a source file names: the folder it records (in the cache), else its own."""
    return Path(data["folder"]) if data.get("folder") else source.parent


def _codebase(found: Codebase | None, given: str | None, folder: Path, files: dict[str, Path]) -> Codebase:
    if given is not None:
        if given not in CODEBASES:
            raise UsageError(f"codebase must be one of {', '.join(CODEBASES)}, got {given!r}")
        return CODEBASES[given]
    if found is not None:
        return found
    if "critic_encoder" in files:
        return CODEBASES["pytorch-cody"]
    raise UsageError(f"{folder}: its critic and actor files alone do not say which codebase wrote them (CURL and "
                     f"SAC-AE save the same layout; the cody_, curl_ or decoder_<step>.pt beside them would); give "
                     f"codebase=curl, sac-ae or pytorch-cody (--codebase-options)")


def _encoder_file(cb: Codebase, files: dict[str, Path], folder: Path) -> tuple[str, Path]:
    for prefix_file, key_prefix in cb.encoder_files:
        if prefix_file in files:
            return key_prefix, files[prefix_file]
    names = " or ".join(f"{p}_<step>.pt" for p, _ in cb.encoder_files)
    raise CheckpointError(f"{folder}: {cb.title} keeps its encoder in {names}, which is not there")


def read_source_file(path: Path) -> tuple[dict[str, Any], bytes]:
    """A source file's JSON, checked, and its bytes.

    Raises:
        CheckpointError: unreadable, another format or a newer version, a field outside what is
            allowed, or a file it names that is not a plain name in its folder.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    data = parse_json_object(path, raw, CheckpointError)
    if data.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a codebase source file (format {json.dumps(data.get('format'))})")
    if not isinstance(data.get("format_version"), int) or data["format_version"] > FORMAT_VERSION:
        raise CheckpointError(f"{path}: format version {data.get('format_version')!r} is not one this cody_tools reads")
    if data.get("codebase") not in CODEBASES or data.get("activation") not in ACTIVATIONS:
        raise CheckpointError(f"{path}: codebase {data.get('codebase')!r} / activation {data.get('activation')!r} "
                              f"not among {', '.join(CODEBASES)} / {', '.join(ACTIVATIONS)}")
    for name in ("step", "render_size", "crop", "action_repeat", "camera"):
        if not isinstance(data.get(name), int) or isinstance(data.get(name), bool) or data[name] < 0:
            raise CheckpointError(f"{path}: {name} must be an integer >= 0, got {json.dumps(data.get(name))}")
    files = data.get("files")
    if not isinstance(files, dict) or not isinstance(files.get("encoder"), str):
        raise CheckpointError(f"{path}: its 'files' must name the encoder file")
    for value in files.values():
        if value is not None and (not isinstance(value, str) or "/" in value or "\\" in value or value in (".", "..")):
            raise CheckpointError(f"{path}: it names {value!r}, not a file beside it")
    if "folder" in data and not (isinstance(data["folder"], str) and os.path.isabs(data["folder"])):
        raise CheckpointError(f"{path}: its 'folder' must be an absolute path, got {json.dumps(data['folder'])}")
    try:
        get_task(str(data.get("task")))
    except UsageError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    return data, raw


class CodebaseSource:
    """A Pytorch-CoDy, CURL or SAC-AE encoder through its source file: an ``EncoderSource``.

    Frozen only (its weights are theirs; transfer trains heads on it). ``digest`` is that of
    the source file's bytes and the encoder file's bytes it loaded; its policy (their actor)
    and dynamics (Pytorch-CoDy's transition model) come from the files beside it.
    """

    kind = "codebase"
    pixels = True
    adapts = True
    trainable = False

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.data, raw = read_source_file(self.path)
        self.codebase = CODEBASES[self.data["codebase"]]
        self.label = f"{self.codebase.title} state_dicts"
        folder, files = model_folder(self.path, self.data), self.data["files"]
        self.encoder_file = folder / files["encoder"]
        self.actor_file = folder / files["actor"] if files.get("actor") else None
        self.dynamics_file = folder / files["dynamics"] if files.get("dynamics") else None
        sd, enc_raw = _load_state_dict(self.encoder_file)
        prefix = dict(self.codebase.encoder_files).get(_STEP_FILE.fullmatch(self.encoder_file.name)[1], "encoder.")
        theirs = encoder_weights(sd, prefix, self.encoder_file)
        self.shapes = read_shapes(theirs, self.encoder_file)
        self.step, self.task = int(self.data["step"]), get_task(self.data["task"]).name
        self.render_size, self.crop = int(self.data["render_size"]), int(self.data["crop"])
        try:
            _check_options(self.codebase, self.shapes, self.data["activation"], self.render_size, self.crop, self.path)
        except UsageError as exc:
            raise CheckpointError(str(exc)) from None
        self.digest = bytes_digest(raw) + bytes_digest(enc_raw)
        self.encoder = build_encoder(theirs, self.shapes, self.data["activation"], self.render_size, self.path,
                                     self.digest)
        self.device = torch.device("cpu")
        self.latent_dim = self.shapes.latent_dim
        self.spec = ObservationSpec(self.shapes.frame_stack, self.crop, "uint8", "rgb", int(self.data["camera"]))
        self.name = folder.name
        self.title = f"{folder.name} ({self.codebase.title} @ {self.step})"
        k, render = self.shapes.frame_stack, self.render_size
        self.meta: dict[str, Any] = {
            "task": self.task, "method": f"{self.codebase.name}:{folder.name}", "env_step": self.step,
            "latent_dim": self.latent_dim, "obs_shape": [3 * k, render, render],
            "arch": {"type": "codebase", "codebase": self.codebase.name},
            "config": {"frame_stack": k, "image_size": render, "action_repeat": int(self.data["action_repeat"]),
                       "episode_length": 1000},
            "source": {"codebase": self.codebase.name, "step": self.step, "encoder": str(self.encoder_file),
                       "activation": self.data["activation"], "render_size": render, "crop": self.crop,
                       "given": self.data.get("given", {})},
        }

    @torch.no_grad()
    def encode(self, obs: np.ndarray | torch.Tensor, batch_size: int = 256) -> np.ndarray:
        """Latents of stacked cody observations: (N, 3k, H, W) uint8 -> float32 (N, latent_dim)."""
        obs_t = torch.as_tensor(obs)
        if obs_t.ndim != 4:
            raise ValueError(f"expected observations of shape (N, 3k, H, W), got {tuple(obs_t.shape)}")
        out = [self.encoder(obs_t[i:i + batch_size]) for i in range(0, obs_t.shape[0], batch_size)]
        return torch.cat(out).numpy() if out else np.zeros((0, self.latent_dim), dtype=np.float32)

    def training_module(self) -> CodebaseEncoder:
        """The frozen encoder behind its crop, for training heads on it."""
        return self.encoder

    def dynamics(self) -> tuple[nn.Module, nn.Module] | None:
        """Pytorch-CoDy's own action encoder and transition model (cody_<step>.pt), else None."""
        if self.dynamics_file is None or not self.dynamics_file.is_file():
            return None
        return load_dynamics(self.dynamics_file, self.latent_dim)

    def policy(self) -> LoadedPolicy | None:
        """Their actor (``actor_<step>.pt``: its own encoder and trunk), or None when not saved."""
        if self.actor_file is None:
            return None
        return load_actor(self)

    def describe(self) -> list[tuple[str, str]]:
        """(field, value) lines for `cody inspect`."""
        s, cb = self.shapes, self.codebase
        crop = f", centre crop {self.crop}" if self.crop != self.render_size else ""
        through = self.path.name if self.path.parent == self.encoder_file.parent else str(self.path)
        return [("kind", f"{cb.title} state_dicts ({cb.repo}), through {through}"),
                ("step", str(self.step)), ("task", f"{self.task} (given: not in their files)"),
                ("observation", f"{s.frame_stack} stacked RGB frames rendered at {self.render_size}{crop}: "
                                f"{3 * s.frame_stack} x {self.crop} x {self.crop} uint8 0-255"),
                ("encoder", f"4 convs of {s.num_filters} (3x3, strides 2,1,1,1), Linear, LayerNorm"
                            f"{', tanh' if self.data['activation'] == 'tanh' else ''} -> {s.latent_dim}"),
                ("latent size", str(s.latent_dim)),
                ("policy", f"their actor ({self.actor_file.name})" if self.actor_file else
                 "none saved (random actions)"),
                ("dynamics", self.dynamics_file.name if self.dynamics_file else "none"),
                ("files", ", ".join(str(p) for p in (self.encoder_file, self.actor_file, self.dynamics_file) if p)),
                ("assumed", f"camera {self.spec.camera}, action repeat {self.data['action_repeat']}, image size "
                            f"{s.image_size} (the even side its Linear fits), actor log-std in "
                            f"[{LOG_STD_BOUNDS[0]:g}, {LOG_STD_BOUNDS[1]:g}]")]


def describe_files(path: Path) -> list[tuple[str, str]]:
    """(field, value) lines of a codebase folder or critic file given without a task (`cody inspect`)."""
    folder = path if path.is_dir() else path.parent
    m = _STEP_FILE.fullmatch(path.name) if not path.is_dir() else None
    with warnings.catch_warnings(record=True):
        found, step, files = detect(folder, int(m[2]) if m else None)
    steps = sorted(set(step_files(folder).get("critic", {})) | set(step_files(folder).get("critic_encoder", {})))
    lines = [("kind", f"{found.title} state_dicts ({found.repo})" if found else
              "CURL or SAC-AE state_dicts (critic and actor alone do not say which)"),
             ("steps", f"{_steps_words(steps)} (this: {step})")]
    cb = found or CODEBASES["curl"]
    prefix, enc_file = _encoder_file(cb, files, folder)
    shapes = read_shapes(encoder_weights(_load_state_dict(enc_file)[0], prefix, enc_file), enc_file)
    lines += [("observation", f"{shapes.frame_stack} stacked RGB frames, {shapes.image_size} px into the encoder"),
              ("encoder", f"4 convs of {shapes.num_filters}, Linear, LayerNorm"
                          f"{', tanh' if found and found.activation == 'tanh' else ''} -> {shapes.latent_dim}"),
              ("files", ", ".join(sorted(p.name for p in files.values()))),
              ("not known", "the task (give --task), the camera (assumed 0), the action repeat (the task's)")]
    return lines


def load_dynamics(path: Path, latent_dim: int) -> tuple[nn.Module, nn.Module]:
    """Pytorch-CoDy's action encoder and transition model from ``cody_<step>.pt``, as cody's modules.

    Raises:
        CheckpointError: a layout that does not map.
    """
    sd, _ = _load_state_dict(path)
    try:
        a0, a2 = sd["action_encoder.net.0.weight"], sd["action_encoder.net.2.weight"]
        t0 = sd["transition_model.net.0.weight"]
        with torch.random.fork_rng(devices=[]):
            psi = ActionEncoder(int(a0.shape[1]), int(a2.shape[0]), int(a0.shape[0]), layernorm=True)
            g = TransitionModel(latent_dim, int(a2.shape[0]), int(t0.shape[0]), layernorm=True)
        psi.load_state_dict({"net.0.0.weight": a0, "net.0.0.bias": sd["action_encoder.net.0.bias"],
                             "net.0.2.weight": a2, "net.0.2.bias": sd["action_encoder.net.2.bias"],
                             "net.1.weight": sd["action_encoder.ln.weight"],
                             "net.1.bias": sd["action_encoder.ln.bias"]})
        g.load_state_dict({**{f"net.0.{i}.{p}": sd[f"transition_model.net.{i}.{p}"] for i in (0, 2, 4)
                              for p in ("weight", "bias")},
                           "net.1.weight": sd["transition_model.ln.weight"],
                           "net.1.bias": sd["transition_model.ln.bias"]})
    except (KeyError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: its dynamics do not map onto cody's "
                              f"({str(exc).splitlines()[0][:120]})") from None
    return psi.eval(), g.eval()


def load_actor(source: CodebaseSource) -> LoadedPolicy:
    """Their actor as a cody policy: the actor's own encoder (its convolutions are the critic's,
    its Linear and LayerNorm its own) and trunk, acting on the frames the source renders.

    Raises:
        CheckpointError: an actor file whose keys do not map.
    """
    path = source.actor_file
    sd, raw = _load_state_dict(path)
    theirs = encoder_weights(sd, "encoder.", path)
    shapes = read_shapes(theirs, path)
    if shapes != source.shapes:
        raise CheckpointError(f"{path}: its encoder {shapes} is not the critic's {source.shapes}")
    trunk = {k[len("trunk."):]: v for k, v in sd.items() if k.startswith("trunk.")}
    unmapped = sorted(k for k in sd if not k.startswith(("trunk.", "encoder.")))
    if unmapped or set(trunk) != {f"{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")}:
        raise CheckpointError(f"{path}: not their actor layout (keys that did not map: "
                              f"{', '.join(unmapped[:6] or sorted(trunk)[:6])})")
    hidden, action_dim = int(trunk["0.weight"].shape[0]), int(trunk["4.weight"].shape[0]) // 2
    encoder = build_encoder(theirs, shapes, source.data["activation"], source.render_size, source.path, source.digest)
    with torch.random.fork_rng(devices=[]):
        actor = Actor(shapes.latent_dim, action_dim, hidden, *LOG_STD_BOUNDS)
    try:
        actor.load_state_dict({f"net.{k}": v for k, v in trunk.items()})
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: its trunk does not fit ({str(exc).splitlines()[0][:120]})") from None
    meta = {**source.meta, "action_dim": action_dim}
    return LoadedPolicy(encoder, actor.eval(), meta, torch.device("cpu"), source.digest + bytes_digest(raw))


# the tools' options ------------------------------------------------------------------------------
def with_sources(paths: list[str], *, task: str | None, step: int | None, options: str | None,
                 option: str = "--task") -> list[str]:
    """``paths`` with each codebase folder or critic file replaced by its source file
    (``prepare``); the others unchanged.

    Raises:
        UsageError: ``--step`` or ``--codebase-options`` given while no path is a codebase's;
            see ``prepare``.
    """
    extra = parse_options(options)
    out, any_codebase = [], False
    for p in paths:
        if p is not None and claims(p):
            any_codebase = True
            out.append(str(prepare(p, task=task, step=step, option=option, **extra)))
        else:
            out.append(p)
    if not any_codebase and (step is not None or extra):
        raise UsageError("--step and --codebase-options apply to Pytorch-CoDy, CURL or SAC-AE model folders; "
                         "none was given")
    return out


def apply(cfg: Any, field: str, option: str = "--task", task_field: str = "task") -> Any:
    """``cfg`` (a tool's config) with its ``field`` (a path, or a list of paths) resolved by
    ``with_sources``, using its ``task``, ``step`` and ``codebase_options`` fields."""
    value = getattr(cfg, field)
    paths = value if isinstance(value, list) else [value]
    resolved = with_sources(paths, task=getattr(cfg, task_field, None), step=getattr(cfg, "step", None),
                            options=getattr(cfg, "codebase_options", None), option=option)
    return replace(cfg, **{field: resolved if isinstance(value, list) else resolved[0]})
