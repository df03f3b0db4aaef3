"""The plots of a run (its learning curve, its reward model's accuracy and the GAN-test, the
paper's Fig. 3) and of a grid (each method's curve over seeds), read from ``metrics.jsonl``
rows."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gapref.metrics import (
    EVAL_MEAN,
    EVAL_STD,
    GAN_AUDIT_AGREEMENT,
    GAN_FINETUNE,
    GAN_HUMAN_ASKED,
    GAN_ORACLE_ACCURACY,
    LABELS_TOTAL,
    ORACLE_ACCURACY,
    POLICY_ACCURACY,
    VAL_ACCURACY,
)
from gapref.rundir import RunDir

FIGSIZE = (7.0, 4.0)


DPI = 120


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


def new_figure() -> Figure:
    """A figure drawn by Agg without touching pyplot's global state (safe in threads/tests)."""
    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, out_png: Path) -> Path:
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=DPI)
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
    fig = new_figure()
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
    return save_figure(fig, out_png)


def _save_accuracy_plot(fig: Figure, ax: Any, ylabel: str, title: str, out_png: Path) -> Path:
    """Finish an accuracy-vs-steps plot (y in [0, 1], a chance line at 0.5) and save it."""
    ax.axhline(0.5, color="0.5", linestyle=":", linewidth=1, label="chance")
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    return save_figure(fig, out_png)


def plot_reward_accuracy(
    rows: Sequence[Mapping[str, Any]], out_png: Path, title: str
) -> Path | None:
    """Reward-model accuracy vs env steps: against the true reward, and on held-out labels.

    ``reward/oracle_accuracy`` is measured on fresh pairs labelled by the true reward (it
    never feeds training); ``reward/val_accuracy`` on held-out pairs of the labels the model
    trains on; ``reward/policy_accuracy`` on pairs of the newest policy's own segments at each
    evaluation (where the policy goes). A dotted line marks chance (0.5).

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
        (POLICY_ACCURACY, "vs true reward (the policy's own segments)", "C3"),
    ]
    data = [(series(rows, key), label, color) for key, label, color in curves]
    if not any(len(steps) for (steps, _), _, _ in data):
        return None
    fig = new_figure()
    ax = fig.add_subplot()
    for (steps, values), label, color in data:
        if len(steps):
            ax.plot(steps, values, color=color, marker="o", markersize=3, label=label)
    return _save_accuracy_plot(fig, ax, "reward-model accuracy", title, out_png)


def flag_set(row: Mapping[str, Any], key: str) -> bool:
    """A logged boolean: true only for JSON ``true`` (or 1); missing or null is false."""
    value = row.get(key)
    return isinstance(value, (bool, int)) and bool(value)


def _person_asked_points(rows: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Where the red "person asked" dots of Fig. 3 go.

    One dot per feedback row with ``gan/human_asked`` > 0, at the GAN-test value logged at
    that step, or at y = 0.02 when none was (e.g. the first round, before the discriminator
    has been trained), so that every round the person was asked stays visible.

    Returns:
        ``(steps, y)``: ``[N]`` int64 env steps and ``[N]`` float64 heights.
    """
    test_steps, test_values = series(rows, GAN_ORACLE_ACCURACY)
    test_at = dict(zip(test_steps.tolist(), test_values.tolist(), strict=True))
    asked_steps, asked = series(rows, GAN_HUMAN_ASKED)
    steps = asked_steps[asked > 0]
    heights = [test_at.get(int(step), 0.02) for step in steps]
    return steps, np.asarray(heights, dtype=np.float64)


def plot_gan_test(rows: Sequence[Mapping[str, Any]], out_png: Path, title: str) -> Path | None:
    """The paper's Fig. 3: the discriminator's accuracy over training, and when a person helped.

    ``gan/oracle_accuracy`` (the "GAN-test": the discriminator against the true reward on
    fresh pairs, evaluation only) is a line; ``gan/audit_agreement`` (how often the person's
    audit answers agreed with it) a second line when logged. Red dots mark the feedback
    rounds where the person was asked (``gan/human_asked`` > 0), on the GAN-test line; a
    dashed vertical line marks each round where a fresh human batch fine-tuned the
    discriminator (``gan/finetune``).

    Args:
        rows: rows as returned by :func:`read_metrics`.
        out_png: where to write the PNG (parent folders are created).
        title: the figure's title.

    Returns:
        ``out_png``, or None if no row logged ``gan/oracle_accuracy``; then nothing is
        written and a stale ``out_png`` from an earlier report is removed.
    """
    test_steps, test_values = series(rows, GAN_ORACLE_ACCURACY)
    if not len(test_steps):
        Path(out_png).unlink(missing_ok=True)
        return None
    fig = new_figure()
    ax = fig.add_subplot()
    ax.plot(test_steps, test_values, color="C0", marker="o", ms=3, label="GAN-test (vs oracle)")
    audit_steps, audit_values = series(rows, GAN_AUDIT_AGREEMENT)
    if len(audit_steps):
        audit_label = "audit agreement with the person"
        ax.plot(audit_steps, audit_values, color="C1", marker="s", ms=3, label=audit_label)
    finetunes = [int(row["step"]) for row in rows if flag_set(row, GAN_FINETUNE)]
    for index, step in enumerate(finetunes):
        # One legend entry however many fine-tunes there were.
        label = "fine-tune" if index == 0 else "_nolegend_"
        ax.axvline(step, color="0.35", linestyle="--", linewidth=1, label=label)
    asked_steps, asked_y = _person_asked_points(rows)
    if len(asked_steps):
        # Above the lines (zorder 2), or a dot on the GAN-test line would be hidden by it.
        ax.scatter(asked_steps, asked_y, color="red", s=28, zorder=3, label="person asked")
    return _save_accuracy_plot(fig, ax, "discriminator accuracy", title, out_png)


# --------------------------------------------------------------------------------------
# Curves over seeds
# --------------------------------------------------------------------------------------


def on_common_grid(
    curves: Sequence[tuple[np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray]:
    """Seeds' curves on one step grid, by linear interpolation over the steps all reached.

    Seeds evaluate at slightly different steps (and a running seed is behind the others), so
    the grid is the union of their steps between the latest first step and the earliest last
    one; no seed is extrapolated.

    Args:
        curves: per seed, ``([N_i]`` steps, ``[N_i]`` values``)``; seeds without points are
            skipped.

    Returns:
        ``(steps, values)``: ``[G]`` int64 steps and ``[K, G]`` float64 values of the K seeds
        with points (``G`` is 0 when their step ranges do not overlap).
    """
    kept = []
    for steps, values in curves:
        if len(steps):
            order = np.argsort(steps, kind="stable")
            kept.append((np.asarray(steps)[order], np.asarray(values, dtype=np.float64)[order]))
    if not kept:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    lo = max(int(s[0]) for s, _ in kept)
    hi = min(int(s[-1]) for s, _ in kept)
    union = np.unique(np.concatenate([s for s, _ in kept]))
    grid = union[(union >= lo) & (union <= hi)].astype(np.int64)
    values = np.stack([np.interp(grid, s, v) for s, v in kept]) if len(grid) else np.zeros((0, 0))
    return grid, values


def _method_curves(
    seeds: Mapping[int, Path], key: str
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[list[dict[str, Any]]]]:
    rows = [RunDir(path).read_metrics() for path in seeds.values()]
    return [series(r, key) for r in rows], rows


def plot_curves(env: str, methods: Mapping[str, Mapping[int, Path]], out_png: Path) -> Path:
    """Fig. 2 for one env: each method's mean eval return vs env steps, ±std over seeds."""
    fig = new_figure()
    ax = fig.add_subplot()
    drawn = 0
    for index, (method, seeds) in enumerate(methods.items()):
        curves, _ = _method_curves(seeds, EVAL_MEAN)
        steps, values = on_common_grid(curves)
        if not len(steps):
            continue
        mean, std = values.mean(axis=0), values.std(axis=0)
        color = f"C{index % 10}"
        label = f"{method} ({len(values)} seed{'s' if len(values) != 1 else ''})"
        ax.plot(steps, mean, color=color, marker="o", markersize=2, label=label)
        ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
        drawn += 1
    if drawn:
        ax.legend(loc="upper left", fontsize="small")
    else:
        ax.text(0.5, 0.5, "no evaluation recorded", transform=ax.transAxes, ha="center",
                va="center", color="0.4")  # fmt: skip
    ax.set_xlabel("env steps")
    ax.set_ylabel("true-reward return (eval)")
    ax.set_title(f"{env}: mean over seeds, band ± std")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, out_png)


def plot_gan_tests(
    env: str, methods: Mapping[str, Mapping[int, Path]], out_png: Path
) -> Path | None:
    """Fig. 3 for one env: each GAN method's mean GAN-test vs steps, red dots where asked.

    A red dot marks each step where the person was asked (``gan/human_asked`` > 0) in any
    seed, on that method's mean line (at 0.02 outside the steps every seed reached).

    Returns:
        ``out_png``, or None (nothing written, a stale file removed) when no method of the
        env logged ``gan/oracle_accuracy``.
    """
    fig = new_figure()
    ax = fig.add_subplot()
    drawn = 0
    for index, (method, seeds) in enumerate(methods.items()):
        curves, rows = _method_curves(seeds, GAN_ORACLE_ACCURACY)
        steps, values = on_common_grid(curves)
        if not len(steps):
            continue
        mean = values.mean(axis=0)
        color = f"C{index % 10}"
        ax.plot(steps, mean, color=color, marker="o", markersize=2, label=f"{method} GAN-test")
        asked = np.unique(
            np.concatenate([s[v > 0] for s, v in (series(r, GAN_HUMAN_ASKED) for r in rows)])
        )
        if len(asked):
            inside = (asked >= steps[0]) & (asked <= steps[-1])
            heights = np.where(inside, np.interp(asked, steps, mean), 0.02)
            ax.scatter(asked, heights, color="red", s=24, zorder=3,
                       label="person asked" if drawn == 0 else "_nolegend_")  # fmt: skip
        drawn += 1
    if not drawn:
        Path(out_png).unlink(missing_ok=True)
        return None
    ax.axhline(0.5, color="0.5", linestyle=":", linewidth=1, label="chance")
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("env steps")
    ax.set_ylabel("discriminator accuracy vs oracle")
    ax.set_title(f"{env}: GAN-test, mean over seeds")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    return save_figure(fig, out_png)
