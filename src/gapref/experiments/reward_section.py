"""How right the learned reward is, in three places: on fresh pairs of recent experience (at
each fit), on pairs of the newest policy's own segments and in the ranking of its segments'
returns (at each evaluation), and over training, whether r̂'s return of the evaluated
episodes rises and falls with their true return. The first can be high while the policy is
led astray; the others measure the reward where the policy goes. For the report and the
grid table; reads metric rows only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import stats

from gapref.experiments.markdown import markdown_table
from gapref.experiments.plots import series
from gapref.metrics import (
    EVAL_LEARNED_MEAN,
    EVAL_MEAN,
    ORACLE_ACCURACY,
    POLICY_ACCURACY,
    POLICY_RANK_CORR,
)

REPORT_WINDOW = 3
"""The report's last evaluations (the grid table's final-return window)."""

MIN_EVALUATIONS = 4
"""Evaluations needed before r̂'s and the true return's co-movement is reported."""


TABLE_FIGURES = ("reward_accuracy", "policy_accuracy", "policy_rank_corr")
"""The grid table's figures of :func:`reward_fit`, in the order a cell shows them."""


def _finite_mean(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else None


def learned_true_correlation(rows: Sequence[Mapping[str, Any]]) -> float | None:
    """Spearman ρ over evaluations between r̂'s return of the evaluated episodes and their
    true return; None with fewer than ``MIN_EVALUATIONS`` or either constant."""
    pairs = [
        (float(r[EVAL_LEARNED_MEAN]), float(r[EVAL_MEAN]))
        for r in rows
        if EVAL_LEARNED_MEAN in r and EVAL_MEAN in r
    ]
    if len(pairs) < MIN_EVALUATIONS:
        return None
    learned, true = np.array(pairs).T
    if np.ptp(learned) == 0 or np.ptp(true) == 0:
        return None
    rho = float(stats.spearmanr(learned, true)[0])
    return rho if math.isfinite(rho) else None


def reward_fit(rows: Sequence[Mapping[str, Any]], window: int) -> dict[str, float | None]:
    """One run's reward-model figures: ``reward_accuracy`` (fresh pairs, the mean over its
    fits), ``policy_accuracy`` and ``policy_rank_corr`` (the mean over the last ``window``
    evaluations that measured them) and ``learned_true_corr``
    (:func:`learned_true_correlation`); None where the run logged none."""
    _, fresh = series(rows, ORACLE_ACCURACY)
    _, accuracy = series(rows, POLICY_ACCURACY)
    _, rank = series(rows, POLICY_RANK_CORR)
    return {
        "reward_accuracy": _finite_mean(fresh),
        "policy_accuracy": _finite_mean(accuracy[-window:]),
        "policy_rank_corr": _finite_mean(rank[-window:]),
        "learned_true_corr": learned_true_correlation(rows),
    }


def _text(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"


def report_lines(
    rows: Sequence[Mapping[str, Any]], window: int = REPORT_WINDOW
) -> list[tuple[str, str]]:
    """The report's summary rows for a run with a reward model; [] without one."""
    fit = reward_fit(rows, window)
    if fit["policy_accuracy"] is None and fit["reward_accuracy"] is None:
        return []
    lines = []
    if fit["policy_accuracy"] is not None:
        lines.append(
            (
                "Reward model on the policy's own segments (last evaluations)",
                f"orders {_text(fit['policy_accuracy'])} of pairs as the true return does; "
                f"rank correlation {_text(fit['policy_rank_corr'])}",
            )
        )
    if fit["learned_true_corr"] is not None:
        lines.append(
            (
                "Learned and true return of the evaluations, over training",
                f"rank correlation {_text(fit['learned_true_corr'])}",
            )
        )
    return lines


def table_lines(summary: Mapping[str, Any]) -> list[str]:
    """The grid table's section: per method and env, the mean over seeds of each figure of
    :func:`reward_fit`; [] for a grid where no run learned a reward."""
    envs, methods, cells = summary["envs"], summary["methods"], summary["cells"]

    def mean(env: str, method: str, key: str) -> float | None:
        runs = (cells[env].get(method) or {}).get("runs", {}).values()
        values = [r[key] for r in runs if r.get(key) is not None]
        return float(np.mean(values)) if values else None

    rows = []
    for method in methods:
        figures = [[mean(env, method, key) for key in TABLE_FIGURES] for env in envs]
        if all(v is None for env_figures in figures for v in env_figures):
            continue
        rows.append([method, *("  /  ".join(_text(v) for v in f) for f in figures)])
    if not rows:
        return []
    return [
        "## The reward model where the policy goes",
        "",
        "Per env: the share of fresh pairs of recent experience the reward model orders as "
        "the true return does (mean over its fits) / the same on pairs of the newest "
        "policy's own segments / the rank correlation of r̂'s and the true returns of those "
        "segments (both the mean over the last evaluations), then the mean over seeds. The "
        "first can be high while the policy is led where r̂ is wrong; the other two say so.",
        "",
        *markdown_table(["method", *envs], rows),
        "",
    ]
