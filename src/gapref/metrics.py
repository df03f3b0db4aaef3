"""Where a run's metrics go: metrics.jsonl (one row per log step) and TensorBoard.

The keys below are the ones something reads back (the report, the grid, ``gapref eval``):
writers and readers both import them, so a renamed metric cannot silently empty a plot.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

# --- keys of metrics.jsonl -----------------------------------------------------------------
EVAL_MEAN = "eval/return_mean"
EVAL_STD = "eval/return_std"
EVAL_LENGTH = "eval/length_mean"
# With a behaviour (the return above is its score): the env's own return, the success measure.
EVAL_ENV_MEAN = "eval/env_return_mean"
EVAL_MEASURE = "eval/measure_mean"
# The final policy's recorded episode (the report's clip), on an env that moves forward:
POLICY_DISTANCE = "eval/policy_episode_distance_m"  # its x at the end minus at the start
POLICY_SECONDS = "eval/policy_episode_seconds"  # simulated time
STEPS_PER_SECOND = "rollout/steps_per_second"
TRUE_RETURN_MEAN = "rollout/true_return_mean"
FEEDBACK_ROUND = "feedback/round"
LABELS_TOTAL = "feedback/labels_total"
REASKED = "feedback/reasked"  # the person's doubted labels asked again this round (--reask)
REASK_CHANGED = "feedback/reask_changed"  # of those answered at once, answered otherwise
HUMAN_SECONDS = "feedback/human_seconds"
ORACLE_ACCURACY = "reward/oracle_accuracy"
VAL_ACCURACY = "reward/val_accuracy"
# At each evaluation, on the newest policy's own rollouts (the truth read for evaluation only):
POLICY_ACCURACY = "reward/policy_accuracy"  # pairs of its segments r̂ orders as the truth
POLICY_RANK_CORR = "reward/policy_rank_corr"  # Spearman ρ of r̂'s and true segment returns
EVAL_LEARNED_MEAN = "eval/learned_return_mean"  # r̂'s return of the evaluated episodes
ABSORBING_REWARD = "reward/absorbing"
EXPLORATION_BONUS = "reward/exploration_bonus"  # disagreement weight: RUNE beta - pessimism
WARM_START_LOSS = "reward/warm_start_loss"  # r̂'s error to the intrinsic reward (RIME)
DYNAMICS_LOSS = "reward/dynamics_loss"  # REED's next-state loss before the fit, in [-1, 1]
# GAN-assisted runs (the discriminator, the paper's C2, labels in the person's place).
DENOISE_DROPPED = "denoise/dropped"  # labels a fit left out (--reward-denoise)
DENOISE_FLIPPED = "denoise/flipped"  # labels a fit trained on flipped
# Simulated people only (the true return is known): how the selection did.
DENOISE_PERSON_WRONG = "denoise/person_wrong"  # the person's labels against the true return
DENOISE_CAUGHT = "denoise/caught"  # of those, dropped or flipped
DENOISE_THROWN = "denoise/right_thrown"  # right answers dropped or flipped
DENOISE_PRECISION = "denoise/precision"
DENOISE_RECALL = "denoise/recall"
GAN_PREFIX = "gan/"
GAN_ORACLE_ACCURACY = "gan/oracle_accuracy"  # the paper's "GAN-test" (Fig. 3)
GAN_AUDIT_AGREEMENT = "gan/audit_agreement"
GAN_HUMAN_ASKED = "gan/human_asked"
GAN_FINETUNE = "gan/finetune"
GAN_FLAGGED = "gan/flagged_human_labels"
GAN_HELDOUT = "gan/heldout_accuracy"  # the out-of-fold accuracy that decides trust
GAN_DRIFT = "gan/drift_statistic"
GAN_COVERAGE = "gan/coverage"  # the share of a trusted round's queries it answered
GAN_TRUSTED = "gan/trusted"
GAN_TEMPERATURE = "gan/temperature"
# The person's new batch, ordered by the discriminator before it fits on it (no oracle
# needed: feedback.gan.prospective_agreement), and how many answers that is over.
GAN_PROSPECTIVE = "gan/prospective_agreement"
GAN_PROSPECTIVE_LABELS = "gan/prospective_labels"
# Evaluation only (the true return): are the discriminator's answers worth more than what the
# reward model already believes? (feedback.gan.answer_diagnostics)
GAN_ANSWERED_ACCURACY = "gan/answered_accuracy"
GAN_REWARD_ON_ANSWERED = "gan/reward_model_on_answered"
GAN_DISAGREEMENT = "gan/disagreement"
GAN_DISAGREEMENT_ACCURACY = "gan/disagreement_accuracy"
SAC_PREFIX = "sac/"
# The last row of a finished run.
DONE = "done"
WALL_SECONDS = "wall_seconds"


def labels_key(source: str) -> str:
    """The key of the cumulative label count of one source (gapref.types.LABEL_SOURCES)."""
    return f"feedback/labels_{source}"


def run_seconds(rows: Iterable[Mapping[str, Any]]) -> tuple[float, int]:
    """The wall seconds behind a run's rows and how many processes logged them.

    Each process's logger starts its ``time`` at 0, so a resumed run's clock falls back where
    a new process took over; the run's time is the sum of each process's last ``time``. The
    work a process did after its last checkpoint is dropped with its rows on resume and is
    not counted: this is what the kept run cost, not everything the machine spent on it.
    """
    total, last, processes = 0.0, None, 0
    for row in rows:
        now = row.get("time")
        if not isinstance(now, int | float):
            continue
        if last is None or now < last:
            total += last or 0.0
            processes += 1
        last = float(now)
    return total + (last or 0.0), processes


class TensorBoardWriter:
    """Scalars into a TensorBoard event file, with TensorBoard's own writer (no torch).

    ``purge_step``: a resumed run's events from this step on replace the first attempt's
    (TensorBoard drops older events at or after a ``SessionLog.START``).
    """

    def __init__(self, logdir: Path, purge_step: int | None = None) -> None:
        # TensorBoard only where a run logs (this module's keys are read everywhere).
        from tensorboard.compat.proto.event_pb2 import Event, SessionLog
        from tensorboard.compat.proto.summary_pb2 import Summary
        from tensorboard.summary.writer.event_file_writer import EventFileWriter

        self._event, self._summary = Event, Summary
        self._writer = EventFileWriter(str(logdir))
        if purge_step is not None:
            self._writer.add_event(
                Event(step=purge_step, session_log=SessionLog(status=SessionLog.START))
            )

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        value_pb = self._summary.Value(tag=tag, simple_value=float(value))
        summary = self._summary(value=[value_pb])
        self._writer.add_event(self._event(wall_time=time.time(), step=int(step), summary=summary))

    def close(self) -> None:
        self._writer.close()


class MetricsLogger:
    """Appends rows to ``path`` (a run's ``metrics.jsonl``, flushed per row) and mirrors them
    to TensorBoard events in ``tensorboard`` (None: none)."""

    def __init__(
        self, path: Path, tensorboard: Path | None = None, purge_step: int | None = None
    ) -> None:
        self.path = path
        self._file = self.path.open("a", encoding="utf-8")
        # On resume, TensorBoard drops the events logged after the checkpoint's step.
        self._tb = TensorBoardWriter(tensorboard, purge_step) if tensorboard else None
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
        if isinstance(value, float) and not math.isfinite(value) and key.startswith(SAC_PREFIX):
            raise NumericalError(
                f"{key} is {value} at env step {step}; the run stopped and its last good "
                f"checkpoint is kept (try a lower --lr)."
            )
