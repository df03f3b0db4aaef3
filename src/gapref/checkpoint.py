"""Crash-safe checkpoints: written atomically, the previous one kept until the new is whole.

``latest.ckpt`` is written as a temporary file, fsynced and renamed over; the one it replaces
becomes ``previous.ckpt`` first. A crash at any moment leaves at least one complete checkpoint,
and a truncated or corrupt ``latest.ckpt`` falls back to ``previous.ckpt`` with a warning.

A checkpoint is a pickle of plain Python and numpy data (the JAX learner's parameters are
converted to numpy before they get here), tagged with the format it was written in. The torch
learner of gapref 0.1 wrote ``latest.pt``; such a run is named as what it is, not unpickled.
"""

from __future__ import annotations

import errno
import os
import pickle
import warnings
from pathlib import Path
from typing import Any

from gapref.rundir import CHECKPOINT_SUFFIX, LATEST_CHECKPOINT, PREVIOUS_CHECKPOINT

SUFFIX, LATEST, PREVIOUS = CHECKPOINT_SUFFIX, LATEST_CHECKPOINT, PREVIOUS_CHECKPOINT

FORMAT = "gapref-jax-1"
"""Written into every checkpoint; one of another format is refused with a sentence."""
_TORCH_ERA = ("latest.pt", "previous.pt", "final.pt")


class CheckpointError(RuntimeError):
    """No usable checkpoint: the message names the directory and what was found."""


class IncompatibleCheckpoint(CheckpointError):
    """A checkpoint another gapref wrote (the torch one of 0.1, another format): a run that
    holds one must not silently start again from step 0."""


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_tmp(state: dict[str, Any], path: Path) -> Path:
    """Write ``state`` to ``.<name>.tmp`` beside ``path``, fsynced; returns that file.

    Raises:
        OSError: naming the file, if it cannot be written (a full disk); nothing is left.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with tmp.open("wb") as f:
            pickle.dump({"format": FORMAT} | state, f, protocol=pickle.HIGHEST_PROTOCOL)
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        tmp.unlink(missing_ok=True)  # what was there before stays as it was
        raise OSError(err.errno or errno.EIO, err.strerror or str(err), str(tmp)) from err
    return tmp


def write(state: dict[str, Any], path: Path) -> Path:
    """Write ``state`` to ``path`` atomically (``final.ckpt``, say)."""
    os.replace(_write_tmp(state, path), path)
    return path


def save(state: dict[str, Any], directory: Path) -> Path:
    """Write ``state`` as ``directory/latest.ckpt``, keeping the one before as ``previous.ckpt``."""
    directory.mkdir(parents=True, exist_ok=True)
    latest = directory / LATEST
    tmp = _write_tmp(state, latest)
    if latest.exists():
        os.replace(latest, directory / PREVIOUS)
    os.replace(tmp, latest)
    _fsync_dir(directory)
    return latest


def read(path: Path) -> dict[str, Any]:
    """The checkpoint in ``path``.

    Raises:
        CheckpointError: one sentence, if it was written by the torch learner of gapref 0.1,
            by another format, or is not a gapref checkpoint.
        Exception: whatever unpickling a torn or corrupt file raises.
    """
    if path.suffix == ".pt":
        raise torch_era_error(path)
    with path.open("rb") as f:
        state = pickle.load(f)
    if not isinstance(state, dict) or "step" not in state:
        raise CheckpointError(f"{path} is not a gapref checkpoint.")
    if state.get("format") != FORMAT:
        raise IncompatibleCheckpoint(
            f"{path} was written in checkpoint format {state.get('format')!r}, not the "
            f"{FORMAT!r} this gapref reads; open it with the gapref that wrote it."
        )
    return state


def torch_era_error(path: Path) -> IncompatibleCheckpoint:
    """The sentence for a checkpoint the torch learner of gapref 0.1 wrote."""
    return IncompatibleCheckpoint(
        f"{path} was written by gapref 0.1 (the torch learner), which this gapref (the JAX "
        "learner) cannot continue or evaluate; start a new run, or use gapref 0.1 for this one."
    )


def check_not_torch_era(directory: Path) -> None:
    """Raise :class:`IncompatibleCheckpoint` if ``directory`` holds only gapref 0.1's
    checkpoints (cheap: looks at the file names only)."""
    if (directory / LATEST).exists() or (directory / PREVIOUS).exists():
        return
    for name in _TORCH_ERA:
        if (directory / name).exists():
            raise torch_era_error(directory / name)


def load(directory: Path) -> tuple[dict[str, Any], Path]:
    """The newest complete checkpoint in ``directory`` and its path."""
    errors = []
    for name in (LATEST, PREVIOUS):
        path = directory / name
        if not path.exists():
            continue
        try:
            return read(path), path
        except IncompatibleCheckpoint:
            raise
        except CheckpointError as err:
            errors.append(str(err).rstrip("."))
        except Exception as err:  # a torn or corrupt file: try the one before
            errors.append(f"{path} is unreadable ({type(err).__name__})")
            warnings.warn(
                f"{path} is unreadable ({err}); trying the previous checkpoint",
                RuntimeWarning,
                stacklevel=2,
            )
    if not errors:
        check_not_torch_era(directory)
    found = "; ".join(errors) if errors else "no checkpoint was written yet"
    raise CheckpointError(f"{directory} holds no usable checkpoint: {found}.")
