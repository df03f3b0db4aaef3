"""Where a run's metrics go: metrics.jsonl (one row per log step) and TensorBoard."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from types import TracebackType

from torch.utils.tensorboard import SummaryWriter


class MetricsLogger:
    """Appends rows to ``metrics.jsonl`` (flushed per row) and mirrors them to TensorBoard."""

    def __init__(self, run_dir: Path, tensorboard: bool = True) -> None:
        self.path = run_dir / "metrics.jsonl"
        self._file = self.path.open("a", encoding="utf-8")
        self._tb = SummaryWriter(str(run_dir / "tb")) if tensorboard else None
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
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())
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
