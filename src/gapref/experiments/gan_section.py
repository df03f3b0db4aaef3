"""The report's "GAN-assisted labeling" section, for a run that logged ``gan/…`` metrics.

Who answered (the person or the discriminator), the human time saved, the discriminator's
accuracy against the oracle (the GAN-test), against the person (audits, prospective
agreement) and against the true return, and the person's labels it flagged, from
``flagged_labels.json``. Reads a run's metric rows and files only, as the report does.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gapref.experiments.labelers import percent as _percent
from gapref.experiments.markdown import markdown_table
from gapref.experiments.plots import flag_set, series
from gapref.metrics import (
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
    labels_key,
)
from gapref.rundir import FLAGGED_LABELS, RunDir
from gapref.types import HUMAN_SOURCES

_FLAGGED_SHOWN = 10
_DISCRIMINATOR_LABELS = labels_key("discriminator")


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


def _gan_summary(
    rows: Sequence[Mapping[str, Any]], counts: Mapping[str, int], bill: str
) -> list[tuple[str, str]]:
    """The GAN-assisted labeling table as (what, value) pairs."""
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
        ("Human time billed", bill),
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


def gan_section(
    rows: Sequence[Mapping[str, Any]],
    run_dir: Path,
    figure: Path | None,
    counts: Mapping[str, int],
    bill: str,
) -> list[str]:
    """The report's "GAN-assisted labeling" section as Markdown lines: the table, the
    GAN-test figure (if drawn) and the flagged labels. ``counts``: the run's labels by
    source; ``bill``: its human-time bill, both as the report's summary gives them."""
    summary = markdown_table(("what", "value"), _gan_summary(rows, counts, bill))
    lines = ["## GAN-assisted labeling", "", *summary, ""]
    if figure is not None:
        lines += [f"![GAN-test]({figure.name})", ""]
    return lines + _flagged_lines(run_dir)
