"""Where a run's source encoder is, and what it was: the folders a transfer run recorded, the
digests that identify its encoder, and the labels ``cody report`` gives them.

A source is found by a path the run recorded, checked against the digest recorded beside it,
then by that digest among the repository's checkpoints; never by a folder's name alone.
"""

from __future__ import annotations

import functools
from collections import defaultdict
from pathlib import Path

from . import runs as run_files
from .errors import CheckpointError, UsageError
from .fileio import file_digest
from .method_table import METHODS, trained_as
from .tasks import TASKS

__all__ = ["SHIPPED_ROOT", "base_label", "encoder_digest", "encoder_name", "markov_digest", "palette_method",
           "run_mode", "source_folders", "source_text", "step_label", "transfer_info", "transfer_source"]

SHIPPED_ROOT = Path(__file__).resolve().parents[1] / run_files.ROOT


def run_mode(cfg: dict) -> str:
    """'frozen' or 'finetuned' for a transfer run (it loaded an encoder), else 'scratch'."""
    if not cfg.get("encoder_init"):
        return "scratch"
    return "frozen" if cfg.get("freeze_encoder", True) else "finetuned"


def transfer_info(path: Path) -> dict:
    """The seed's transfer.json of a transfer arm, else {}."""
    info = path.parent / run_files.TRANSFER_INFO
    if run_files.transfer_arm_of(path) and info.is_file():
        return run_files.read_json(path.parent, run_files.TRANSFER_INFO)
    return {}


def transfer_source(cfg: dict, path: Path) -> tuple[str, str | None]:
    """(method, task) of a transfer run's encoder: from its seed's transfer.json, else the
    source run's config.json (in a folder ``source_folders`` finds), else the recorded source
    folder's name (``<task>-<method>[-seed<N>]``); (folder name, None) when none of them tells."""
    data = transfer_info(path)
    if "source_task" in data and "source_method" in data:
        return data["source_method"], data["source_task"]
    for src in source_folders(cfg, path):
        if (src / run_files.CONFIG).is_file():
            data = run_files.read_json(src)
            if "task" in data and "method" in data:
                return trained_as(data), data["task"]
    src = Path(cfg["encoder_init"]).parent
    parsed = run_files.parse_run_name(src.name, TASKS, METHODS)
    return (parsed[1], parsed[0]) if parsed else (src.name, None)


def _recorded_match(path: Path, digest: object) -> bool:
    """Whether ``path`` holds the source a digest was recorded of (no digest: whether it exists)."""
    if not isinstance(digest, str):
        return path.exists()
    file = run_files.encoder_file(path)
    return file.is_file() and file_digest(file) == digest


def source_folders(cfg: dict, path: Path) -> list[Path]:
    """Folders that may hold the source run, each by a path the run recorded, never guessed from a
    name: the arm's source.json path (relative to the arm) and the seed's transfer.json
    source_path (relative to the seed folder), each only where the file there has the digest
    recorded beside it; then, for folders of older versions, config.json's encoder_init and
    transfer.json's checkpoint (a relative one was relative to where `cody transfer` ran: here,
    or the repository's root); where none of those exists, the folders under the repository's
    checkpoints/ whose encoder.pt has the recorded digest (a source and its arms committed apart)."""
    info, side = transfer_info(path), run_files.source_info(path)
    found = []
    if isinstance(side.get("path"), str) and _recorded_match(path / side["path"], side.get("digest")):
        found.append(path / side["path"])
    if isinstance(info.get("source_path"), str) and \
            _recorded_match(path.parent / info["source_path"], info.get("source_digest")):
        found.append(path.parent / info["source_path"])
    found += _recorded_paths(cfg, info)
    if not any(p.exists() for p in found):  # moved apart: the repository's copy of the same file
        digests = {d for d in (side.get("digest"), info.get("source_digest")) if isinstance(d, str)}
        found += [folder for d in digests for folder in _checkpoints_by_digest().get(d, [])]
    return [p if p.is_dir() else p.parent for p in found]


@functools.cache
def _checkpoints_by_digest() -> dict[str, list[Path]]:
    """The run folders under the repository's checkpoints/ (one level down, and the campaign's),
    by the digest of their encoder.pt: where a source committed under another path is found by
    the digest a transfer run recorded of it (the file itself, not its name)."""
    by_digest: dict[str, list[Path]] = defaultdict(list)
    for file in sorted([*SHIPPED_ROOT.glob(f"*/{run_files.ENCODER}"), *SHIPPED_ROOT.glob(f"campaign/*/{run_files.ENCODER}")]):
        by_digest[file_digest(file)].append(file.parent)
    return dict(by_digest)


def _recorded_paths(cfg: dict, info: dict) -> list[Path]:
    """The source paths of older folders: config.json's encoder_init and transfer.json's
    checkpoint, each relative one also from the repository's root (where `cody transfer` ran)."""
    recorded = [Path(cfg["encoder_init"])] + ([Path(info["checkpoint"])] if info.get("checkpoint") else [])
    return recorded + [SHIPPED_ROOT.parent / p for p in recorded if not p.is_absolute()]


def _digest_at(paths: list[Path]) -> str | None:
    """``encoders.source_digest`` of the first of ``paths`` that holds a readable encoder."""
    from .encoders import source_digest

    for path in paths:
        if path.exists():
            try:
                return source_digest(path)
            except (CheckpointError, UsageError):
                continue
    return None


def encoder_digest(cfg: dict, path: Path) -> str | None:
    """The digest (``EncoderSource.digest``) of the encoder the transfer run in ``path`` loaded:
    the one its source.json or its seed's transfer.json records, else (folders of older versions)
    that of the file at a path it recorded, where one is; None where neither tells."""
    info = transfer_info(path)
    for recorded in (run_files.source_info(path).get("digest"), info.get("source_digest")):
        if isinstance(recorded, str):
            return recorded
    return _digest_at(_recorded_paths(cfg, info))


def markov_digest(row: dict) -> str | None:
    """The encoder digest of a markov.json row: the one it records, else (files of older versions)
    that of the file at its checkpoint path, from here or from the repository's root."""
    if isinstance(row.get("digest"), str):
        return row["digest"]
    if not isinstance(row.get("checkpoint"), str):
        return None
    ckpt = Path(row["checkpoint"])
    return _digest_at([ckpt] + ([] if ckpt.is_absolute() else [SHIPPED_ROOT.parent / ckpt]))


def encoder_name(encoder_init: str) -> str:
    """A loaded encoder's short name: its run folder's for a cody encoder.pt, else its file's stem
    (an external encoder's sidecar and network file share it)."""
    path = Path(encoder_init)
    return path.parent.name if path.name == run_files.ENCODER else path.stem


def _env_steps(folder: Path) -> int | None:
    """Env steps of the run in ``folder``: its config.json's ``steps``, else its encoder.pt's ``env_step``."""
    if (folder / run_files.CONFIG).is_file():
        steps = run_files.read_json(folder).get("steps")
        if isinstance(steps, int):
            return steps
    if (folder / run_files.ENCODER).is_file():
        from .checkpoints import read_checkpoint

        step = read_checkpoint(folder / run_files.ENCODER, None, mmap=True).get("env_step")
        return step if isinstance(step, int) else None
    return None


def _precision(folder: Path) -> str | None:
    """The precision the run in ``folder`` trained in, by its config.json's ``amp``: "bfloat16"
    (autocast) or "float32"; None where its config does not say."""
    if not (folder / run_files.CONFIG).is_file():
        return None
    amp = run_files.read_json(folder).get("amp")
    return None if not isinstance(amp, bool) else "bfloat16" if amp else "float32"


def source_text(cfg: dict, path: Path) -> str:
    """What a run was given before its task: "none" from scratch, else e.g. "100K env steps of
    cartpole-balance (cody, bfloat16), frozen", the budget and precision read off the source
    run's files ("env steps unknown" when no path the run recorded leads to them; no precision
    where its config does not say)."""
    if not cfg.get("encoder_init"):
        return "none"
    method, task = transfer_source(cfg, path)
    for folder in source_folders(cfg, path):
        steps = _env_steps(folder)
        if steps is not None:
            precision = _precision(folder)
            label = f"{method}, {precision}" if precision else method
            what = f"{task} ({label})" if task else label
            return f"{step_label(steps)} env steps of {what}, {run_mode(cfg)}"
    what = f"{task} ({method})" if task else method
    return f"{what} (env steps unknown), {run_mode(cfg)}"


def palette_method(cfg: dict, path: Path) -> str:
    """The method whose colour a run's curve takes: a transfer run takes its source's."""
    method = transfer_source(cfg, path)[0] if cfg.get("encoder_init") else trained_as(cfg)
    return base_label(method.split("[")[0])


# config fields that only say what a run writes or where it ran, never what it learns: seeds of
# one arm may differ in them and still pool


def base_label(label: str) -> str:
    """A label without the settings ``name_differences`` added (for the paper's numbers)."""
    return label.split(" [")[0]


def step_label(step: int) -> str:
    """100000 -> '100K'; steps that are not whole thousands stay as they are."""
    return f"{step // 1000}K" if step % 1000 == 0 else str(step)
