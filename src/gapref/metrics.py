"""Where a run's metrics go: metrics.jsonl (one row per log step) and TensorBoard."""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from pathlib import Path
from types import TracebackType

from tensorboard.compat.proto.event_pb2 import Event, SessionLog
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.summary.writer.event_file_writer import EventFileWriter


class TensorBoardWriter:
    """Scalars into a TensorBoard event file, with TensorBoard's own writer (no torch).

    ``purge_step``: a resumed run's events from this step on replace the first attempt's
    (TensorBoard drops older events at or after a ``SessionLog.START``).
    """

    def __init__(self, logdir: Path, purge_step: int | None = None) -> None:
        self._writer = EventFileWriter(str(logdir))
        if purge_step is not None:
            self._writer.add_event(
                Event(step=purge_step, session_log=SessionLog(status=SessionLog.START))
            )

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        summary = Summary(value=[Summary.Value(tag=tag, simple_value=float(value))])
        self._writer.add_event(Event(wall_time=time.time(), step=int(step), summary=summary))

    def close(self) -> None:
        self._writer.close()


class MetricsLogger:
    """Appends rows to ``metrics.jsonl`` (flushed per row) and mirrors them to TensorBoard."""

    def __init__(
        self, run_dir: Path, tensorboard: bool = True, purge_step: int | None = None
    ) -> None:
        self.path = run_dir / "metrics.jsonl"
        self._file = self.path.open("a", encoding="utf-8")
        # On resume, TensorBoard drops the events logged after the checkpoint's step.
        self._tb = TensorBoardWriter(run_dir / "tb", purge_step) if tensorboard else None
        self._start = time.monotonic()

    def log(self, step: int, metrics: dict[str, float | int | bool]) -> dict[str, object]:
        """Write one row; non-finite floats become null in JSON (and are skipped in TB)."""
        row: dict[str, object] = {
            "step": int(step),
            "time": round(time.monotonic() - self._start, 3),
        }
        for key, value in metrics.items():
            if isinstance(value, float) and not math.isfinite(value):
                row[key] = None
            else:
                row[key] = value
        try:
            self._file.write(json.dumps(row) + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as err:  # a full disk: name the file (a torn line is dropped on resume)
            raise OSError(err.errno, err.strerror, str(self.path)) from err
        if self._tb is not None:
            for key, value in metrics.items():
                if (
                    isinstance(value, int | float)
                    and not isinstance(value, bool)
                    and math.isfinite(value)
                ):
                    self._tb.add_scalar(key, value, step)
        return row

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class NumericalError(RuntimeError):
    """A loss or a network output became NaN or infinite; the message says which and when."""


def check_finite(metrics: dict[str, float | int | bool], step: int) -> None:
    """Raise NumericalError naming the first non-finite metric."""
    for key, value in metrics.items():
        if isinstance(value, float) and not math.isfinite(value) and key.startswith("sac/"):
            raise NumericalError(
                f"{key} is {value} at env step {step}; the run stopped and its last good "
                f"checkpoint is kept (try a lower --lr)."
            )


def truncate_metrics(path: Path, step: int) -> int:
    """Keep the rows of ``path`` logged at or before ``step`` (a resumed run logs the rest again).

    A torn last line (a crash mid-write) is dropped with a warning. Returns the rows kept.
    """
    if not path.exists():
        return 0
    lines = path.read_text(encoding="utf-8").splitlines()
    kept: list[str] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                warnings.warn(
                    f"{path}:{number} is a torn line from a crash; dropped",
                    RuntimeWarning,
                    stacklevel=2,
                )
                continue
            raise ValueError(f"{path}:{number} is not valid JSON; the file is damaged") from None
        if row.get("step", 0) <= step and not row.get("done"):
            kept.append(line)
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(k + "\n" for k in kept), encoding="utf-8")
    os.replace(tmp, path)
    return len(kept)
