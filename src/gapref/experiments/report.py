"""The Markdown report of one finished (or crashed) run, with its plots, from its files only.

A run directory holds ``config.json`` and ``metrics.jsonl`` (one JSON object per log step,
each with ``step`` and ``time``), and a GAN-assisted run may add ``flagged_labels.json``.
Everything here reads only those files, so a run can be plotted again at any time without
training, and a run that crashed mid-write still gets a report: its torn last line is
dropped with a warning.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gapref.behaviours import BEHAVIOURS
from gapref.experiments.labelers import labeler_rows
from gapref.experiments.labelers import percent as _percent
from gapref.experiments.markdown import format_duration, markdown_table
from gapref.experiments.plots import (
    flag_set,
    plot_gan_test,
    plot_learning_curve,
    plot_reward_accuracy,
    series,
)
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
    GAN_ANSWERED_ACCURACY,
    GAN_AUDIT_AGREEMENT,
    GAN_DISAGREEMENT,
    GAN_DISAGREEMENT_ACCURACY,
    GAN_FINETUNE,
    GAN_FLAGGED,
    GAN_ORACLE_ACCURACY,
    GAN_PREFIX,
    GAN_PROSPECTIVE,
    GAN_PROSPECTIVE_LABELS,
    GAN_REWARD_ON_ANSWERED,
    HUMAN_SECONDS,
    LABELS_TOTAL,
    ORACLE_ACCURACY,
    WALL_SECONDS,
    labels_key,
    run_seconds,
)
from gapref.rundir import FLAGGED_LABELS, RunDir
from gapref.types import HUMAN_SOURCES, LABEL_SOURCES

_FLAGGED_SHOWN = 10
_DISCRIMINATOR_LABELS = labels_key("discriminator")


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


def has_gan_data(rows: Iterable[Mapping[str, Any]]) -> bool:
    """Whether a run logged any ``gan/…`` metric, i.e. ran a GAN-assisted method."""
    return any(
        value is not None and key.startswith(GAN_PREFIX)
        for row in rows
        for key, value in row.items()
    )


def _last_value(rows: Sequence[Mapping[str, Any]], key: str, missing: str) -> str:
    """The last logged value of ``key`` with its step, or ``missing``."""
    steps, values = series(rows, key)
    if not len(steps):
        return missing
    return f"{values[-1]:.3f} (step {int(steps[-1]):,})"


def discriminator_answers(rows: Sequence[Mapping[str, Any]]) -> dict[str, float | None]:
    """Over a run, how right the discriminator's answers were against the true return
    (:func:`gapref.feedback.gan.answer_diagnostics`), each round weighted by the answers it
    gave: ``right`` (its answers), ``reward_model_right`` (the reward model's order of the
    same pairs before it learned from them) and ``right_where_disagrees`` (its answers where
    the two differ, weighted by how many did). None where no round measured it (runs from
    before these metrics, or without a discriminator)."""
    rounds = [row for row in rows if _DISCRIMINATOR_LABELS in row]
    counts = np.diff([0] + [int(row[_DISCRIMINATOR_LABELS]) for row in rounds])

    def mean(key: str, extra: str | None = None) -> float | None:
        values, weights = [], []
        for n, row in zip(counts, rounds, strict=True):
            value = row.get(key)
            weight = float(n) * (float(row.get(extra) or 0.0) if extra else 1.0)
            if value is not None and np.isfinite(value) and weight > 0:
                values.append(float(value))
                weights.append(weight)
        return float(np.average(values, weights=weights)) if weights else None

    return {
        "right": mean(GAN_ANSWERED_ACCURACY),
        "reward_model_right": mean(GAN_REWARD_ON_ANSWERED),
        "right_where_disagrees": mean(GAN_DISAGREEMENT_ACCURACY, GAN_DISAGREEMENT),
    }


def _gan_summary(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, str]]:
    """The GAN-assisted labeling table as (what, value) pairs."""
    _, counts = label_counts(rows)
    person = sum(counts[source] for source in HUMAN_SOURCES)
    discriminator = counts["discriminator"]
    answered = person + discriminator
    _, flagged = series(rows, GAN_FLAGGED)
    return [
        (f"Labels from the person ({' + '.join(sorted(HUMAN_SOURCES))})", f"{person:,}"),
        ("Labels from the discriminator", f"{discriminator:,}"),
        (
            "Share of answers given by the discriminator",
            f"{_percent(discriminator, answered)} ({discriminator:,} of {answered:,})",
        ),
        ("Human time billed", _bill(rows)),
        # Every answer the discriminator gave is one the person did not have to give.
        (
            "Human time saved vs. a person labelling every query "
            "(the paper reports about 99.8% on Hopper)",
            _percent(answered - person, answered),
        ),
        (
            "GAN-test (discriminator vs oracle), last",
            _last_value(rows, GAN_ORACLE_ACCURACY, "not measured"),
        ),
        (
            "Audit agreement with the person, last",
            _last_value(rows, GAN_AUDIT_AGREEMENT, "no audits yet"),
        ),
        (
            "The person's new batches ordered as the person did, by the discriminator before "
            "it fitted on them",
            _prospective_line(rows),
        ),
        (
            "Its answers right against the true return (the reward model's order of the same "
            "pairs before it learned from them)",
            _answers_line(discriminator_answers(rows)),
        ),
        ("Fine-tunes", f"{sum(flag_set(row, GAN_FINETUNE) for row in rows)}"),
        ("Flagged human labels (likely mistakes)", f"{int(flagged[-1]) if len(flagged) else 0:,}"),
    ]


def _prospective_line(rows: Sequence[Mapping[str, Any]]) -> str:
    """The prospective agreement pooled over the run's batches: what the discriminator makes
    of the policy's recent states, as the person judges them (no oracle needed)."""
    agreed = decided = batches = 0.0
    for row in rows:
        n, share = row.get(GAN_PROSPECTIVE_LABELS), row.get(GAN_PROSPECTIVE)
        if n and share is not None and math.isfinite(share):
            agreed, decided, batches = agreed + share * n, decided + n, batches + 1
    if not decided:
        return "not measured"
    plural = "es" if batches != 1 else ""
    return (
        f"{agreed / decided:.3f} ({round(agreed)} of {int(decided)}, {int(batches)} batch{plural})"
    )


def _answers_line(answers: Mapping[str, float | None]) -> str:
    if answers["right"] is None:
        return "not measured"
    line = f"{answers['right']:.3f}"
    if answers["reward_model_right"] is not None:
        line += f" ({answers['reward_model_right']:.3f})"
    if answers["right_where_disagrees"] is not None:
        line += f"; {answers['right_where_disagrees']:.3f} where the two differ"
    return line


def _flagged_lines(run_dir: Path) -> list[str]:
    """The flagged-labels table (the most confident contradictions first), or a note."""
    run = RunDir(run_dir)
    if not run.flagged_labels.is_file():
        return []
    try:
        flagged = run.read_flagged_labels()
    except ValueError as err:
        # A damaged side file must not cost the run its report; say so in the report.
        warnings.warn(str(err), RuntimeWarning, stacklevel=3)
        return [f"`{FLAGGED_LABELS}` could not be read: {err}", ""]
    if not flagged:
        return []
    shown = sorted(flagged, key=lambda e: -abs(float(e["label"]) - float(e["discriminator"])))
    shown = shown[:_FLAGGED_SHOWN]
    table = [
        (f"{int(e['query_id'])}", f"{float(e['label']):.2f}", f"{float(e['discriminator']):.3f}")
        for e in shown
    ]
    count = f"{len(flagged):,} human label" + (" is" if len(flagged) == 1 else "s are")
    which = (
        f"the {len(shown)} most confident are shown, all are in `{FLAGGED_LABELS}`"
        if len(shown) < len(flagged)
        else "all are shown"
    )
    lines = [
        "### Flagged human labels",
        "",
        f"In all, {count} confidently contradicted by the calibrated discriminator (likely "
        f"mistakes); {which}.",
        "",
    ]
    header = ("query id", "person's label", "discriminator's P(first preferred)")
    return [*lines, *markdown_table(header, table), ""]


def _gan_section(
    rows: Sequence[Mapping[str, Any]], run_dir: Path, figure: Path | None
) -> list[str]:
    summary = markdown_table(("what", "value"), _gan_summary(rows))
    lines = ["## GAN-assisted labeling", "", *summary, ""]
    if figure is not None:
        lines += [f"![GAN-test]({figure.name})", ""]
    return lines + _flagged_lines(run_dir)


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
        lines += _gan_section(rows, run_dir, gan_test)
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
