"""Plots and a Markdown report for one finished (or crashed) run, read only from its files.

A run directory holds ``config.json`` and ``metrics.jsonl`` (one JSON object per log step,
each with ``step`` and ``time``). Everything here reads only those two files, so a run can be
plotted again at any time without training, and a run that crashed mid-write still gets a
report: its torn last line is dropped with a warning.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gapref.types import LABEL_SOURCES

# Keys of metrics.jsonl that the report reads (the trainer writes them; see DESIGN.md).
EVAL_MEAN = "eval/return_mean"
EVAL_STD = "eval/return_std"
LABELS_TOTAL = "feedback/labels_total"
HUMAN_SECONDS = "feedback/human_seconds"
ORACLE_ACCURACY = "reward/oracle_accuracy"
VAL_ACCURACY = "reward/val_accuracy"

_FIGSIZE = (7.0, 4.0)
_DPI = 120


# --------------------------------------------------------------------------------------
# Reading a run
# --------------------------------------------------------------------------------------


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """Read ``metrics.jsonl``: one JSON object per line, in the order they were logged.

    Blank lines are skipped. A last line that is not valid JSON is what a crash in the
    middle of a write leaves behind; it is dropped with a warning so that the rows before it
    can still be plotted. A bad line anywhere else means the file is damaged, not torn, and
    raises.

    Args:
        path: the ``metrics.jsonl`` file.

    Returns:
        The rows, each a dict with at least an integer ``step``.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if a line other than the last is not JSON, or any line is not a JSON
            object with an integer ``step``; the message names the file and line number.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No metrics file at {path}; a run directory holds metrics.jsonl.")
    # Number the non-blank lines by their real line numbers so messages point into the file.
    numbered = [
        (lineno, line)
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
        if line.strip()
    ]
    rows: list[dict[str, Any]] = []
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
            raise ValueError(f"{path}:{lineno}: line is not valid JSON ({err}).") from err
        if not isinstance(row, dict):
            raise ValueError(f"{path}:{lineno}: expected a JSON object, got {type(row).__name__}.")
        # bool is an int subclass; a step of ``true`` is a bug in the writer, not a step.
        step = row.get("step")
        if not isinstance(step, int) or isinstance(step, bool):
            raise ValueError(f"{path}:{lineno}: row has no integer 'step' (got {step!r}).")
        rows.append(row)
    return rows


def read_config(path: Path) -> dict[str, Any]:
    """Read a run's ``config.json``, which must hold a JSON object.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: if the file is not a JSON object.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No config file at {path}; a run directory holds config.json.")
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: config is not valid JSON ({err}).") from err
    if not isinstance(config, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(config).__name__}.")
    return config


def series(rows: Iterable[Mapping[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """One metric over time, from the rows that logged it.

    Rows without ``key`` (or with it set to null) are skipped; the logged order is kept.

    Args:
        rows: rows as returned by :func:`read_metrics`.
        key: a metric name such as ``"eval/return_mean"``.

    Returns:
        ``(steps, values)``: ``[N]`` int64 env steps and ``[N]`` float64 values; both empty
        when no row has ``key``.

    Raises:
        ValueError: if a value of ``key`` is not a number.
    """
    steps: list[int] = []
    values: list[float] = []
    for row in rows:
        value = row.get(key)
        if value is None:
            continue
        try:
            values.append(float(value))
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"Metric {key!r} at step {row.get('step')!r} is {value!r}, not a number."
            ) from err
        steps.append(int(row["step"]))
    return np.asarray(steps, dtype=np.int64), np.asarray(values, dtype=np.float64)


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------


def _new_figure() -> Figure:
    """A figure drawn by Agg without touching pyplot's global state (safe in threads/tests)."""
    fig = Figure(figsize=_FIGSIZE, dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, out_png: Path) -> Path:
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=_DPI)
    return out_png


def plot_learning_curve(rows: Sequence[Mapping[str, Any]], out_png: Path, title: str) -> Path:
    """True-reward evaluation return vs env steps, with the labels spent on a second axis.

    The return's mean is drawn with a ±std band (std is taken as 0 where a row lacks it).
    When the run logged ``feedback/labels_total``, the cumulative labels are a step line on
    the right-hand axis, so one can see how much feedback bought each gain in return. A run
    without evaluation rows still gets a figure that says so, rather than no file.

    Args:
        rows: rows as returned by :func:`read_metrics`.
        out_png: where to write the PNG (parent folders are created).
        title: the figure's title.

    Returns:
        ``out_png``.
    """
    fig = _new_figure()
    ax = fig.add_subplot()
    eval_rows = [row for row in rows if row.get(EVAL_MEAN) is not None]
    steps = np.asarray([int(row["step"]) for row in eval_rows], dtype=np.int64)
    mean = np.asarray([float(row[EVAL_MEAN]) for row in eval_rows], dtype=np.float64)
    std = np.asarray([float(row.get(EVAL_STD) or 0.0) for row in eval_rows], dtype=np.float64)

    handles = []
    if len(steps):
        (line,) = ax.plot(steps, mean, color="C0", marker="o", markersize=3, label="eval return")
        band = ax.fill_between(
            steps, mean - std, mean + std, color="C0", alpha=0.2, linewidth=0, label="± std"
        )
        handles += [line, band]
    else:
        ax.text(
            0.5,
            0.5,
            "no evaluation recorded",
            transform=ax.transAxes,
            ha="center",
            va="center",
            color="0.4",
        )
    ax.set_xlabel("env steps")
    ax.set_ylabel("true-reward return (eval)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)

    label_steps, labels_total = series(rows, LABELS_TOTAL)
    if len(label_steps):
        # Carry the count on to the run's last step: no new labels after the last round is
        # part of the picture, not missing data.
        last_step = max(int(row["step"]) for row in rows)
        if last_step > label_steps[-1]:
            label_steps = np.append(label_steps, last_step)
            labels_total = np.append(labels_total, labels_total[-1])
        ax2 = ax.twinx()
        (label_line,) = ax2.step(
            label_steps, labels_total, where="post", color="C1", label="labels used (cumulative)"
        )
        ax2.set_ylabel("labels used (cumulative)")
        ax2.set_ylim(bottom=0)
        handles.append(label_line)
    if handles:
        ax.legend(handles=handles, labels=[h.get_label() for h in handles], loc="upper left")
    fig.tight_layout()
    return _save(fig, out_png)


def plot_reward_accuracy(
    rows: Sequence[Mapping[str, Any]], out_png: Path, title: str
) -> Path | None:
    """Reward-model accuracy vs env steps: against the true reward, and on held-out labels.

    ``reward/oracle_accuracy`` is measured on fresh pairs labelled by the true reward (it
    never feeds training); ``reward/val_accuracy`` on held-out pairs of the labels the model
    trains on. A dotted line marks chance (0.5).

    Args:
        rows: rows as returned by :func:`read_metrics`.
        out_png: where to write the PNG (parent folders are created).
        title: the figure's title.

    Returns:
        ``out_png``, or None (and no file written) if the run logged neither accuracy.
    """
    curves = [
        (ORACLE_ACCURACY, "vs true reward (fresh pairs)", "C2"),
        (VAL_ACCURACY, "on held-out labels", "C4"),
    ]
    data = [(series(rows, key), label, color) for key, label, color in curves]
    if not any(len(steps) for (steps, _), _, _ in data):
        return None
    fig = _new_figure()
    ax = fig.add_subplot()
    for (steps, values), label, color in data:
        if len(steps):
            ax.plot(steps, values, color=color, marker="o", markersize=3, label=label)
    ax.axhline(0.5, color="0.5", linestyle=":", linewidth=1, label="chance")
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("env steps")
    ax.set_ylabel("reward-model accuracy")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    return _save(fig, out_png)


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------


def format_duration(seconds: float) -> str:
    """A duration for a person to read: ``"0 s"``, ``"1 min 15 s"``, ``"1 h 2 min"``.

    Below an hour it is shown to the second; from an hour on, to the minute (seconds would
    be noise in a bill of hours).

    Raises:
        ValueError: if ``seconds`` is negative or not finite.
    """
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"A duration must be a finite number of seconds >= 0, got {seconds!r}.")
    whole = round(seconds)
    if whole < 60:
        return f"{whole} s"
    if whole < 3600:
        minutes, secs = divmod(whole, 60)
        return f"{minutes} min {secs} s"
    hours, minutes = divmod(round(seconds / 60), 60)
    return f"{hours} h {minutes} min"


def _flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as one level with dotted keys: ``{"sac": {"lr": 3e-4}}`` → ``sac.lr``."""
    flat: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flatten(value, prefix=f"{name}."))
        else:
            flat[name] = value
    return flat


def _cell(value: Any) -> str:
    """A value as a Markdown table cell: JSON for non-strings, pipes escaped."""
    text = value if isinstance(value, str) else json.dumps(value)
    return text.replace("|", "\\|").replace("\n", " ")


def _table(header: tuple[str, str], rows: Sequence[tuple[str, str]]) -> list[str]:
    lines = [f"| {header[0]} | {header[1]} |", "| --- | --- |"]
    lines += [f"| {_cell(name)} | {_cell(value)} |" for name, value in rows]
    return lines


def _last_with(rows: Sequence[Mapping[str, Any]], keys: Iterable[str]) -> Mapping[str, Any] | None:
    """The last row that logged any of ``keys``, or None."""
    keys = tuple(keys)
    for row in reversed(rows):
        if any(row.get(key) is not None for key in keys):
            return row
    return None


def _summary(rows: Sequence[Mapping[str, Any]], config: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The report's summary table as (what, value) pairs."""
    summary: list[tuple[str, str]] = []

    # Evaluation (true reward): the last row is the policy the run ended with.
    eval_rows = [row for row in rows if row.get(EVAL_MEAN) is not None]
    if eval_rows:
        last = eval_rows[-1]
        std = last.get(EVAL_STD)
        final = f"{float(last[EVAL_MEAN]):.1f}"
        if std is not None:
            final += f" ± {float(std):.1f}"
        summary.append(("Final eval return", f"{final} (step {int(last['step']):,})"))
        best = max(eval_rows, key=lambda row: float(row[EVAL_MEAN]))
        summary.append(
            ("Best eval return", f"{float(best[EVAL_MEAN]):.1f} (step {int(best['step']):,})")
        )
    else:
        summary.append(("Eval return", "no evaluation was recorded"))

    reached = max((int(row["step"]) for row in rows), default=0)
    planned = config.get("steps")
    steps_text = f"{reached:,}"
    if isinstance(planned, int) and not isinstance(planned, bool):
        steps_text += f" of {planned:,}"
    summary.append(("Env steps reached", steps_text))

    # Label counts are cumulative, so the last feedback row holds the run's totals.
    label_keys = [f"feedback/labels_{source}" for source in LABEL_SOURCES]
    feedback = _last_with(rows, [LABELS_TOTAL, *label_keys]) or {}
    counts = {
        source: int(feedback.get(f"feedback/labels_{source}") or 0) for source in LABEL_SOURCES
    }
    for source, count in counts.items():
        summary.append((f"Labels: {source}", f"{count:,}"))
    total = feedback.get(LABELS_TOTAL)
    summary.append(
        ("Labels: total", f"{int(total if total is not None else sum(counts.values())):,}")
    )
    rounds = feedback.get("feedback/round")
    if rounds is not None:
        summary.append(("Feedback rounds", f"{int(rounds)}"))

    # human_seconds is cumulative (the sum over every human label so far): its last value
    # is the bill.
    _, human_seconds = series(rows, HUMAN_SECONDS)
    billed = float(human_seconds[-1]) if len(human_seconds) else 0.0
    summary.append(("Human time billed", f"{format_duration(billed)} ({billed / 3600:.2f} h)"))

    oracle_steps, oracle_acc = series(rows, ORACLE_ACCURACY)
    if len(oracle_acc):
        summary.append(
            (
                "Reward-model accuracy vs true reward (last)",
                f"{oracle_acc[-1]:.3f} (step {int(oracle_steps[-1]):,})",
            )
        )

    _, wall = series(rows, "wall_seconds")
    _, times = series(rows, "time")
    if len(wall):
        summary.append(("Wall time", format_duration(float(wall[-1]))))
    elif len(times):
        summary.append(("Wall time", f"{format_duration(float(times[-1]))} (last logged row)"))
    return summary


def write_report(run_dir: Path) -> Path:
    """Write ``report.md`` and its plots into a run directory.

    Reads ``config.json`` and ``metrics.jsonl``; writes ``learning_curve.png``,
    ``reward_accuracy.png`` (only if the run logged reward-model accuracy) and ``report.md``
    with a summary table (returns, steps, labels by source, the human-time bill, wall time),
    the plots and the config.

    Args:
        run_dir: the run's directory, e.g. ``runs/hopper-gan-175``.

    Returns:
        The path of ``report.md``.

    Raises:
        FileNotFoundError: if ``run_dir`` lacks ``config.json`` or ``metrics.jsonl``.
        ValueError: if either file is malformed (see :func:`read_metrics`).
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir / "config.json")
    rows = read_metrics(run_dir / "metrics.jsonl")
    env = str(config.get("env", "unknown env"))
    method = str(config.get("method", "unknown method"))
    seed = config.get("seed")
    name = f"{env} — {method}" + (f" (seed {seed})" if seed is not None else "")

    curve = plot_learning_curve(rows, run_dir / "learning_curve.png", name)
    accuracy = plot_reward_accuracy(rows, run_dir / "reward_accuracy.png", name)
    if accuracy is None:
        # A stale plot from an earlier report of this directory would contradict this one.
        (run_dir / "reward_accuracy.png").unlink(missing_ok=True)

    lines = [f"# {name}", "", f"Run directory: `{run_dir.name}`, {len(rows)} metric rows.", ""]
    if not any(row.get(EVAL_MEAN) is not None for row in rows):
        lines += ["**No evaluation was recorded in this run**, so there is no return to show.", ""]
    lines += ["## Summary", "", *_table(("what", "value"), _summary(rows, config)), ""]
    lines += ["## Learning curve", "", f"![learning curve]({curve.name})", ""]
    if accuracy is not None:
        lines += ["## Reward-model accuracy", "", f"![reward-model accuracy]({accuracy.name})", ""]
    flat = _flatten(config)
    lines += ["## Config", "", *_table(("key", "value"), list(flat.items())), ""]

    report = run_dir / "report.md"
    report.write_text("\n".join(lines), encoding="utf-8")
    return report
