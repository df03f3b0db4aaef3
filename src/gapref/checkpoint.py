"""Crash-safe checkpoints: written atomically, the previous one kept until the new is whole.

``latest.pt`` is written as a temporary file, fsynced and renamed over; the one it replaces
becomes ``previous.pt`` first. A crash at any moment leaves at least one complete checkpoint,
and a truncated or corrupt ``latest.pt`` falls back to ``previous.pt`` with a warning.
"""

from __future__ import annotations

import errno
import os
import warnings
from pathlib import Path
from typing import Any

import torch

LATEST, PREVIOUS = "latest.pt", "previous.pt"


class CheckpointError(RuntimeError):
    """No usable checkpoint: the message names the directory and what was found."""


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save(state: dict[str, Any], directory: Path) -> Path:
    """Write ``state`` as ``directory/latest.pt``, keeping the one before as ``previous.pt``."""
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / f".{LATEST}.tmp"
    try:
        with tmp.open("wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
    except (OSError, RuntimeError) as err:  # torch reports a failed write as RuntimeError
        tmp.unlink(missing_ok=True)  # latest.pt and previous.pt stay as they were
        code = getattr(err, "errno", None) or errno.EIO
        raise OSError(code, getattr(err, "strerror", None) or str(err), str(tmp)) from err
    latest = directory / LATEST
    if latest.exists():
        os.replace(latest, directory / PREVIOUS)
    os.replace(tmp, latest)
    _fsync_dir(directory)
    return latest


def load(directory: Path) -> tuple[dict[str, Any], Path]:
    """The newest complete checkpoint in ``directory`` and its path."""
    errors = []
    for name in (LATEST, PREVIOUS):
        path = directory / name
        if not path.exists():
            continue
        try:
            state = torch.load(path, weights_only=False)
        except Exception as err:  # a torn or corrupt file: try the one before
            errors.append(f"{path} is unreadable ({type(err).__name__})")
            warnings.warn(
                f"{path} is unreadable ({err}); trying the previous checkpoint",
                RuntimeWarning,
                stacklevel=2,
            )
            continue
        if not isinstance(state, dict) or "step" not in state:
            errors.append(f"{path} is not a gapref checkpoint")
            continue
        return state, path
    found = "; ".join(errors) if errors else "no checkpoint was written yet"
    raise CheckpointError(f"{directory} holds no usable checkpoint: {found}.")
