"""The Markdown report of one finished (or crashed) run, with its plots, from its files only.

A run directory holds ``config.json`` and ``metrics.jsonl`` (one JSON object per log step,
each with ``step`` and ``time``), and a GAN-assisted run may add ``flagged_labels.json``.
Everything here reads only those files, so a run can be plotted again at any time without
training, and a run that crashed mid-write still gets a report: its torn last line is
dropped with a warning. A GAN-assisted run's own section is
:mod:`gapref.experiments.gan_section`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from gapref.behaviours import BEHAVIOURS
from gapref.experiments.gan_section import gan_section, has_gan_data
from gapref.experiments.labelers import labeler_rows
from gapref.experiments.markdown import format_duration, markdown_table
from gapref.experiments.plots import (
    plot_gan_test,
    plot_learning_curve,
    plot_reward_accuracy,
    series,
)
from gapref.experiments.reward_section import report_lines as reward_report_lines
from gapref.metrics import (
    DENOISE_CAUGHT,
    DENOISE_PERSON_WRONG,
    DENOISE_PRECISION,
    DENOISE_RECALL,
    DENOISE_THROWN,
    EVAL_ENV_MEAN,
    EVAL_MEAN,
    EVAL_MEASURE,
    EVAL_STD,
    FEEDBACK_ROUND,
    HUMAN_SECONDS,
    LABELS_TOTAL,
    ORACLE_ACCURACY,
    POLICY_DISTANCE,
    POLICY_SECONDS,
    WALL_SECONDS,
    labels_key,
    run_seconds,
)
from gapref.rundir import RunDir
from gapref.types import LABEL_SOURCES

# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------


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


def _last_with(rows: Sequence[Mapping[str, Any]], keys: Iterable[str]) -> Mapping[str, Any] | None:
    """The last row that logged any of ``keys``, or None."""
    keys = tuple(keys)
    for row in reversed(rows):
        if any(row.get(key) is not None for key in keys):
            return row
    return None


def label_counts(
    rows: Sequence[Mapping[str, Any]],
) -> tuple[Mapping[str, Any], dict[str, int]]:
    """The last feedback row and the run's label counts by source (0 where not logged)."""
    # Label counts are cumulative, so the last feedback row holds the run's totals.
    label_keys = [labels_key(source) for source in LABEL_SOURCES]
    feedback = _last_with(rows, [LABELS_TOTAL, *label_keys]) or {}
    counts = {source: int(feedback.get(labels_key(source)) or 0) for source in LABEL_SOURCES}
    return feedback, counts


def _bill(rows: Sequence[Mapping[str, Any]]) -> str:
    """The human-time bill, e.g. ``"14 min 35 s (0.24 h)"``."""
    # human_seconds is cumulative (the sum over every human label so far): its last value
    # is the bill.
    _, human_seconds = series(rows, HUMAN_SECONDS)
    billed = float(human_seconds[-1]) if len(human_seconds) else 0.0
    return f"{format_duration(billed)} ({billed / 3600:.2f} h)"


def _label_summary(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """The labels by source, their total, the rounds and the person's billed time."""
    feedback, counts = label_counts(rows)
    lines = [(f"Labels: {source}", f"{count:,}") for source, count in counts.items()]
    total = feedback.get(LABELS_TOTAL)
    lines.append(
        ("Labels: total", f"{int(total if total is not None else sum(counts.values())):,}")
    )
    rounds = feedback.get(FEEDBACK_ROUND)
    if rounds is not None:
        lines.append(("Feedback rounds", f"{int(rounds)}"))
    lines.append(("Human time billed", _bill(rows)))
    return lines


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

    summary += _behaviour_summary(eval_rows, config)
    summary += _distance_summary(rows)

    reached = max((int(row["step"]) for row in rows), default=0)
    planned = config.get("steps")
    steps_text = f"{reached:,}"
    if isinstance(planned, int) and not isinstance(planned, bool):
        steps_text += f" of {planned:,}"
    summary.append(("Env steps reached", steps_text))

    if "teacher" in config and config["teacher"] is None:
        # real-reward and behaviour-reward: no one was asked anything.
        behaviour = config.get("behaviour") or config.get("behaviour_fn")
        taught_by = "the behaviour's score" if behaviour else "the env's own reward"
        summary.append(("Labels", f"none: trained on {taught_by}"))
    else:
        summary += _label_summary(rows)

    oracle_steps, oracle_acc = series(rows, ORACLE_ACCURACY)
    if len(oracle_acc):
        summary.append(
            (
                "Reward-model accuracy vs true reward (last)",
                f"{oracle_acc[-1]:.3f} (step {int(oracle_steps[-1]):,})",
            )
        )

    summary += reward_report_lines(rows)

    denoised = _last_with(rows, (DENOISE_PERSON_WRONG,))
    if denoised is not None:
        summary.append(("Person's labels against the true return", _denoise_text(denoised)))

    seconds, processes = run_seconds(rows)
    if processes:
        wall = format_duration(seconds)
        if processes > 1:
            wall += f" in {processes} processes (work a stop lost after a checkpoint not counted)"
        elif not any(WALL_SECONDS in row for row in rows):
            wall += " (last logged row)"
        summary.append(("Wall time", wall))
    return summary


def _behaviour_summary(
    eval_rows: Sequence[Mapping[str, Any]], config: Mapping[str, Any]
) -> list[tuple[str, str]]:
    """A behaviour run's name, success measure and the env's own return, at the last
    evaluation (nothing for a run on the env's reward)."""
    name, fn = config.get("behaviour"), config.get("behaviour_fn")
    if not (name or fn):
        return []
    behaviour = BEHAVIOURS.get(str(name)) if name else None
    rows = [("Behaviour", f"{name} ({behaviour.source})" if behaviour else f"{fn}")]
    last = eval_rows[-1] if eval_rows else {}
    if last.get(EVAL_MEASURE) is not None:
        measure = behaviour.measure if behaviour else "success measure"
        rows.append((f"Final {measure}", f"{float(last[EVAL_MEASURE]):.2f}"))
    if last.get(EVAL_ENV_MEAN) is not None:
        rows.append(("Final return on the env's own reward", f"{float(last[EVAL_ENV_MEAN]):.1f}"))
    return rows


def _distance_summary(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """How far the recorded episode (the clip above) went, on an env that moves forward."""
    last = _last_with(rows, (POLICY_DISTANCE, POLICY_SECONDS))
    if last is None:
        return []
    metres, seconds = float(last[POLICY_DISTANCE]), float(last[POLICY_SECONDS])
    way = "forward" if metres >= 0 else "backward"
    return [
        (
            "Recorded episode",
            f"moved {abs(metres):.2f} m {way} in {seconds:.1f} s ({metres / seconds:.2f} m/s)",
        )
    ]


def _denoise_text(row: Mapping[str, Any]) -> str:
    """The person's labels against the true return, and what the last fit's label selection
    (or the discriminator's flags) made of them, in words."""
    if DENOISE_CAUGHT not in row:
        wrong = int(row[DENOISE_PERSON_WRONG])
        return f"{wrong} wrong; nothing set labels aside (step {int(row['step']):,})"
    wrong, caught = int(row[DENOISE_PERSON_WRONG]), int(row.get(DENOISE_CAUGHT, 0))
    thrown = int(row.get(DENOISE_THROWN, 0))
    text = f"{wrong} wrong; the last fit set aside {caught} of them and {thrown} right ones"
    shares = [row.get(DENOISE_PRECISION), row.get(DENOISE_RECALL)]
    if all(isinstance(x, float) and math.isfinite(x) for x in shares):
        text += f" (precision {shares[0]:.2f}, recall {shares[1]:.2f})"
    return text + f" (step {int(row['step']):,})"


def write_report(run_dir: Path) -> Path:
    """Write ``report.md`` and its plots into a run directory.

    Reads ``config.json`` and ``metrics.jsonl``; writes ``learning_curve.png``,
    ``reward_accuracy.png`` (only if the run logged reward-model accuracy) and ``report.md``
    with a summary table (returns, steps, labels by source, the human-time bill, wall time),
    the plots and the config. A GAN-assisted run (one that logged ``gan/…`` metrics) also
    gets a "GAN-assisted labeling" section: who answered, the human time saved, the
    discriminator's accuracy, ``gan_test.png`` (paper Fig. 3, if the GAN-test was logged)
    and the human labels it flagged (from ``flagged_labels.json``, if present). The versions
    the run started on (``versions.json``) close it.

    Args:
        run_dir: the run's directory, e.g. ``runs/hopper-gan-175``.

    Returns:
        The path of ``report.md``.

    Raises:
        FileNotFoundError: if ``run_dir`` lacks ``config.json`` or ``metrics.jsonl``.
        ValueError: if either file is malformed (see :func:`read_metrics`).
    """
    run = RunDir(run_dir)
    run_dir = run.path
    config = run.read_config()
    rows = run.read_metrics()
    env = str(config.get("env", "unknown env"))
    method = str(config.get("method", "unknown method"))
    seed = config.get("seed")
    name = f"{env} — {method}" + (f" (seed {seed})" if seed is not None else "")

    curve = plot_learning_curve(rows, run.file("learning_curve.png"), name)
    accuracy = plot_reward_accuracy(rows, run.file("reward_accuracy.png"), name)
    if accuracy is None:
        # A stale plot from an earlier report of this directory would contradict this one.
        run.file("reward_accuracy.png").unlink(missing_ok=True)
    gan_test = plot_gan_test(rows, run.file("gan_test.png"), name)

    lines = [f"# {name}", "", f"Run directory: `{run_dir.name}`, {len(rows)} metric rows.", ""]
    if run.policy_strip.is_file():
        lines += [f"![the learned policy, left to right]({run.policy_strip.name})", ""]
        if run.policy_clip.is_file():
            lines += [f"[Watch the learned policy]({run.policy_clip.name}) (one episode).", ""]
    if not any(row.get(EVAL_MEAN) is not None for row in rows):
        lines += ["**No evaluation was recorded in this run**, so there is no return to show.", ""]
    lines += ["## Summary", "", *markdown_table(("what", "value"), _summary(rows, config)), ""]
    lines += ["## Learning curve", "", f"![learning curve]({curve.name})", ""]
    if accuracy is not None:
        lines += ["## Reward-model accuracy", "", f"![reward-model accuracy]({accuracy.name})", ""]
    if has_gan_data(rows):
        _, counts = label_counts(rows)
        lines += gan_section(rows, run_dir, gan_test, counts, _bill(rows))
    people = labeler_rows(run_dir)
    if people:
        header = (
            "labeler",
            "answers",
            "undone",
            "median seconds",
            "share",
            "second looks",
            "agreement",
        )
        lines += ["## Who labeled", "", *markdown_table(header, people), ""]
    flat = _flatten(config)
    lines += ["## Config", "", *markdown_table(("key", "value"), list(flat.items())), ""]
    if versions := run.read_versions():
        table = markdown_table(("package", "version"), list(versions.items()))
        lines += ["## Ran on", "", *table, ""]

    report = run.report
    report.write_text("\n".join(lines), encoding="utf-8")
    return report
