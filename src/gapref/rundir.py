"""A run folder: every file name in it, and the reading and writing of its small files.

::

    runs/<name>/
      config.json          every setting of the run (flat, by flag name; presets resolved)
      metrics.jsonl        one JSON object per log step, each with ``step`` and ``time``
      status.json          what training is doing, for the labeling page (replaced atomically)
      prefs.sqlite         every query and label (only :mod:`gapref.data.store` opens it)
      checkpoints/         latest.ckpt, previous.ckpt, final.ckpt (:mod:`gapref.checkpoint`)
      clips/               the queried segments as MP4 (web labeling only)
      tb/                  TensorBoard events
      flagged_labels.json  person labels the discriminator confidently contradicts (GAN runs)
      policy_states.npy    MuJoCo states of one episode of the final policy (train.finish)
      policy.mp4, policy.png   that episode as a clip and a strip of frames (render)
      report.md, learning_curve.png, ...   written from the files above (experiments.report)
      run.lock             held (flock) by the one process training here
      console.log          a grid cell's console output (experiments.reproduce)

Readers of a run (the report, the grid, the page, ``gapref eval``) go through :class:`RunDir`,
so a file's name and format live here once. The metric keys inside ``metrics.jsonl`` are
constants in :mod:`gapref.metrics`.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gapref.metrics import DONE

CONFIG = "config.json"
METRICS = "metrics.jsonl"
STATUS = "status.json"
VERSIONS = "versions.json"
PREFS = "prefs.sqlite"
CHECKPOINTS = "checkpoints"
CHECKPOINT_SUFFIX = ".ckpt"
#: The checkpoints' names under checkpoints/ (written by :mod:`gapref.checkpoint`).
LATEST_CHECKPOINT, PREVIOUS_CHECKPOINT, FINAL_CHECKPOINT = (
    f"{name}{CHECKPOINT_SUFFIX}" for name in ("latest", "previous", "final")
)
CLIPS = "clips"
TENSORBOARD = "tb"
FLAGGED_LABELS = "flagged_labels.json"
REPORT = "report.md"
LOCK = "run.lock"
CONSOLE_LOG = "console.log"
POLICY_STATES = "policy_states.npy"
POLICY_CLIP = "policy.mp4"
POLICY_STRIP = "policy.png"

#: Files whose presence marks a folder as a gapref run.
RUN_FILES = (CONFIG, METRICS, PREFS, CHECKPOINTS)


def env_dir_name(env_id: str) -> str:
    """An env id as one directory or file name: a Control Suite id's slash becomes a dash
    (``dm_control/walker-walk-v0``: ``dm_control-walker-walk-v0``)."""
    return env_id.replace("/", "-")


def _write_atomic(path: Path, text: str) -> None:
    """Replace ``path`` whole: a reader sees the old file or the new one, never half of one."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


@dataclass(frozen=True)
class RunDir:
    """The folder of one run; paths are properties, small files have a reader and a writer."""

    path: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))

    # --- paths ---

    @property
    def config(self) -> Path:
        return self.path / CONFIG

    @property
    def metrics(self) -> Path:
        return self.path / METRICS

    @property
    def status(self) -> Path:
        return self.path / STATUS

    @property
    def prefs(self) -> Path:
        return self.path / PREFS

    @property
    def checkpoints(self) -> Path:
        return self.path / CHECKPOINTS

    @property
    def clips(self) -> Path:
        return self.path / CLIPS

    @property
    def tensorboard(self) -> Path:
        return self.path / TENSORBOARD

    @property
    def flagged_labels(self) -> Path:
        return self.path / FLAGGED_LABELS

    @property
    def versions(self) -> Path:
        return self.path / VERSIONS

    @property
    def report(self) -> Path:
        return self.path / REPORT

    @property
    def lock(self) -> Path:
        return self.path / LOCK

    @property
    def console_log(self) -> Path:
        return self.path / CONSOLE_LOG

    @property
    def final_checkpoint(self) -> Path:
        """The policy alone, for ``gapref eval`` (``latest.ckpt`` holds everything else)."""
        return self.checkpoints / FINAL_CHECKPOINT

    @property
    def policy_states(self) -> Path:
        return self.path / POLICY_STATES

    @property
    def policy_clip(self) -> Path:
        return self.path / POLICY_CLIP

    @property
    def policy_strip(self) -> Path:
        return self.path / POLICY_STRIP

    def clip(self, query_id: int, side: str) -> Path:
        """``clips/<query_id>_a.mp4`` (the left, first segment) or ``_b.mp4`` (the right).

        Built from an int and one of two letters: nothing a client sends names a file.
        """
        return self.clips / f"{int(query_id)}_{'a' if side == 'a' else 'b'}.mp4"

    def file(self, name: str) -> Path:
        """Another file of the run (a plot the report writes)."""
        return self.path / name

    def checkpoint(self, name: str, suffix: str = CHECKPOINT_SUFFIX) -> Path:
        """``checkpoints/<name><suffix>``: ``final``, ``latest`` or ``previous``."""
        return self.checkpoints / f"{name}{suffix}"

    def is_run(self) -> bool:
        """Whether the folder already holds a run (any of :data:`RUN_FILES`)."""
        return self.path.is_dir() and any((self.path / name).exists() for name in RUN_FILES)

    # --- policy_states.npy ---

    def write_policy_states(self, states: Any) -> None:
        """Save ``[H, S]`` MuJoCo states of one episode (replaced whole, never half-written)."""
        import numpy as np

        tmp = self.policy_states.with_name(f".{POLICY_STATES}.tmp")
        with tmp.open("wb") as f:
            np.save(f, np.asarray(states))
        os.replace(tmp, self.policy_states)

    def read_policy_states(self) -> Any:
        """The saved ``[H, S]`` states, or None if the run saved none."""
        import numpy as np

        if not self.policy_states.is_file():
            return None
        return np.load(self.policy_states)

    # --- config.json ---

    def write_config(self, data: dict[str, Any]) -> None:
        _write_atomic(self.config, json.dumps(data, indent=2) + "\n")

    def read_config(self) -> dict[str, Any]:
        """The saved config as a JSON object.

        Raises:
            FileNotFoundError: if the run has no ``config.json``.
            ValueError: if it is not a JSON object.
        """
        return read_config(self.config)

    def saved_env(self) -> str | None:
        """The env id the saved config names; None if it names none or cannot be read."""
        try:
            env = self.read_config().get("env")
        except (OSError, ValueError):
            return None
        return env if isinstance(env, str) else None

    # --- metrics.jsonl ---

    def read_metrics(self) -> list[dict[str, Any]]:
        """Every row of ``metrics.jsonl`` (see :func:`read_metrics`)."""
        return read_metrics(self.metrics)

    def last_metrics_row(self) -> dict[str, Any] | None:
        """The last complete row, read from the file's tail (cheap on big files); None if none."""
        try:
            with self.metrics.open("rb") as file:
                file.seek(0, os.SEEK_END)
                file.seek(max(0, file.tell() - 8192))
                tail = file.read().decode("utf-8", errors="replace")
        except OSError:
            return None
        for line in reversed(tail.splitlines()):
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a torn last line, or the cut-off first line of the tail
            if isinstance(row, dict):
                return row
        return None

    def truncate_metrics(self, step: int) -> int:
        """Keep the rows logged at or before ``step`` (a resumed run logs the rest again).

        Read as :func:`read_metrics` reads (a torn last line, a crash mid-write, is dropped
        with a warning). Returns the rows kept.
        """
        if not self.metrics.exists():
            return 0
        kept = [
            line
            for line, row in metric_lines(self.metrics)
            if row["step"] <= step and not row.get(DONE)
        ]
        _write_atomic(self.metrics, "".join(k + "\n" for k in kept))
        return len(kept)

    # --- status.json ---

    def write_status(self, **status: object) -> None:
        """Tell the labeling page what training is doing (replaced atomically)."""
        _write_atomic(self.status, json.dumps(status))

    def read_status(self) -> dict[str, Any]:
        """``status.json`` as a dict; ``{}`` while it is missing or not a JSON object yet."""
        try:
            status = json.loads(self.status.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return status if isinstance(status, dict) else {}

    # --- versions.json ---

    def write_versions(self, versions: dict[str, str]) -> None:
        """What the run started on (:mod:`gapref.versions`)."""
        _write_atomic(self.versions, json.dumps(versions, indent=2) + "\n")

    def read_versions(self) -> dict[str, str]:
        """``versions.json``; ``{}`` for a run from before it was written, or one unreadable
        (it informs a warning, it decides nothing)."""
        try:
            versions = json.loads(self.versions.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        if not isinstance(versions, dict):
            return {}
        return {str(k): str(v) for k, v in versions.items()}

    # --- flagged_labels.json ---

    def write_flagged_labels(self, flagged: list[dict[str, Any]]) -> None:
        _write_atomic(self.flagged_labels, json.dumps(flagged, indent=2) + "\n")

    def read_flagged_labels(self) -> list[dict[str, Any]]:
        """The person labels the discriminator confidently contradicts.

        A JSON list of ``{"query_id": int, "label": float, "discriminator": float, "source":
        str}``: the person's label and the calibrated discriminator's probability that the
        first segment is preferred.

        Raises:
            FileNotFoundError: if the file does not exist.
            ValueError: if it is not such a list; the message names the file and entry.
        """
        path = self.flagged_labels
        missing = f"No flagged-labels file at {path}."
        flagged = _read_json(path, "the flagged-labels file", list, missing)
        for index, entry in enumerate(flagged):
            ok = isinstance(entry, dict) and isinstance(entry.get("query_id"), int)
            ok = ok and all(
                isinstance(entry.get(key), (int, float)) and not isinstance(entry.get(key), bool)
                for key in ("label", "discriminator")
            )
            if not ok:
                raise ValueError(
                    f"{path}: entry {index} is {entry!r}; expected an object with an integer "
                    "'query_id' and numbers 'label' and 'discriminator'."
                )
        return flagged


def metric_lines(path: Path) -> list[tuple[str, dict[str, Any]]]:
    """Read a ``metrics.jsonl``: one JSON object per line, in the order they were logged.

    Blank lines are skipped. A last line that is not valid JSON is what a crash in the
    middle of a write leaves behind; it is dropped with a warning so that the rows before it
    can still be plotted. A bad line anywhere else means the file is damaged, not torn, and
    raises.

    Returns:
        Each row as its line and as a dict with at least an integer ``step``.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if a line other than the last is not JSON, or any line is not a JSON
            object with an integer ``step``; the message names the file and line number.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No metrics file at {path}; a run directory holds {METRICS}.")
    # Number the non-blank lines by their real line numbers so messages point into the file.
    numbered = [
        (lineno, line)
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
        if line.strip()
    ]
    rows: list[tuple[str, dict[str, Any]]] = []
    for index, (lineno, line) in enumerate(numbered):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            if index == len(numbered) - 1:
                warnings.warn(
                    f"{path}:{lineno}: dropping the torn last line (a crash mid-write?): {err}",
                    RuntimeWarning,
                    stacklevel=2,
                )
                break
            raise ValueError(
                f"{path}:{lineno}: line is not valid JSON ({err}); the file is damaged."
            ) from err
        if not isinstance(row, dict):
            raise ValueError(f"{path}:{lineno}: expected a JSON object, got {type(row).__name__}.")
        # bool is an int subclass; a step of ``true`` is a bug in the writer, not a step.
        step = row.get("step")
        if not isinstance(step, int) or isinstance(step, bool):
            raise ValueError(f"{path}:{lineno}: row has no integer 'step' (got {step!r}).")
        rows.append((line, row))
    return rows


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``metrics.jsonl``, in the order they were logged (:func:`metric_lines`)."""
    return [row for _, row in metric_lines(path)]


def read_config(path: Path) -> dict[str, Any]:
    """Read a run's ``config.json``, which must hold a JSON object.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the file is not a JSON object.
    """
    path = Path(path)
    missing = f"No config file at {path}; a run directory holds {CONFIG}."
    config: dict[str, Any] = _read_json(path, "config", dict, missing)
    return config


def _read_json(path: Path, what: str, kind: type, missing: str) -> Any:
    """The JSON value in ``path``, which must be a ``kind`` (dict: an object, list: a list).

    Raises:
        FileNotFoundError: ``missing``, if there is no such file.
        ValueError: naming the file, if it is not valid JSON or not a ``kind``.
    """
    if not path.is_file():
        raise FileNotFoundError(missing)
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: {what} is not valid JSON ({err}).") from err
    if not isinstance(value, kind):
        expected = "a JSON object" if kind is dict else "a JSON list"
        raise ValueError(f"{path}: expected {expected}, got {type(value).__name__}.")
    return value
