"""The protocol every table of learning results follows, and its aggregates.

One table holds cells of one gapref commit and one set of library versions (each cell's
``versions.json``), the same seeds on every row, and each row's returns scored against the
reference row (real-reward, or behaviour-reward for a behaviour) on those seeds and steps.
Its aggregates are the field's reliable-evaluation practice (Agarwal et al. 2021, "Deep RL at
the Edge of the Statistical Precipice", as the ``rliable`` package computes them):

- the normalised score of a run: its final return over the reference row's mean final
  return on the same env, seeds and steps (1.0 = the true reward's level);
- the interquartile mean (IQM) of the normalised scores over every (env, seed) of a row,
  with a 95% interval from the stratified bootstrap (each env's seeds resampled with
  replacement, the envs kept);
- the probability of improvement of a row over the person's default preset: the mean over
  envs of P(X > Y) + P(X = Y) / 2 for a seed X of the row and a seed Y of the preset (the
  Mann-Whitney U statistic over n m), with its own stratified-bootstrap interval.

Mean ± std of the final return per env stand beside them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from gapref.errors import ConfigError
from gapref.experiments.markdown import markdown_table
from gapref.presets import PERSON_METHOD
from gapref.rundir import RunDir
from gapref.versions import PACKAGES

BOOTSTRAP_REPS = 2000
"""Bootstrap resamples of each interval (rliable's examples use 2000 to 50000)."""
CONFIDENCE = 0.95
"""The intervals' coverage."""
BOOTSTRAP_SEED = 0
"""The resampling's seed: the same grid gives the same intervals."""
MIN_SEEDS = 5
"""Seeds a row needs before a table decides anything by it."""

#: The entries of ``versions.json`` that must agree across a table's cells: the commit,
#: Python and every recorded library (gapref's own version is its commit here).
COMPARED_VERSIONS = ("gapref_commit", "python", *(p for p in PACKAGES if p != "gapref"))
NOT_RECORDED = "not recorded"


# --------------------------------------------------------------------------------------
# The statistics
# --------------------------------------------------------------------------------------


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean: the mean of the middle 50% of ``scores`` (any shape, pooled),
    as rliable's ``metrics.aggregate_iqm`` (``scipy.stats.trim_mean`` cutting 25% each end)."""
    return float(stats.trim_mean(np.asarray(scores, float).reshape(-1), 0.25))


def _pooled_iqm(tasks: Sequence[np.ndarray]) -> float:
    return iqm(np.concatenate([np.asarray(t, float) for t in tasks]))


def probability_of_improvement(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> float:
    """P(X > Y) averaged over tasks: ``x[i]`` and ``y[i]`` are the two rows' scores on task
    ``i`` (any number of seeds each); ties count a half, as the Mann-Whitney U statistic."""
    if len(x) != len(y) or not x:
        raise ValueError("probability_of_improvement needs the same tasks on both sides")
    per_task = []
    for xi, yi in zip(x, y, strict=True):
        a, b = np.asarray(xi, float)[:, None], np.asarray(yi, float)[None, :]
        per_task.append(float(((a > b) + 0.5 * (a == b)).mean()))
    return float(np.mean(per_task))


def _resample(tasks: Sequence[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
    """One stratified resample: each task's runs drawn with replacement, the tasks kept."""
    return [np.asarray(t)[rng.integers(0, len(t), len(t))] for t in tasks]


def bootstrap_interval(
    statistic: Callable[..., float],
    *rows: Sequence[np.ndarray],
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, float]:
    """The percentile interval of ``statistic(*rows)`` under the stratified bootstrap.

    Each argument is one row's scores per task; every row is resampled on its own within
    each task (rliable's ``StratifiedBootstrap``, percentile method).
    """
    rng = np.random.default_rng(seed)
    draws = np.array([statistic(*(_resample(row, rng) for row in rows)) for _ in range(reps)])
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(draws, [tail, 100.0 - tail])
    return float(low), float(high)


def iqm_with_interval(tasks: Sequence[np.ndarray], **kw: Any) -> dict[str, Any]:
    """``{"iqm", "interval": [low, high]}`` of one row's scores per task."""
    return {
        "iqm": _pooled_iqm(tasks),
        "interval": list(bootstrap_interval(_pooled_iqm, tasks, **kw)),
    }


# --------------------------------------------------------------------------------------
# One commit, one set of libraries
# --------------------------------------------------------------------------------------


def _recorded(versions: Mapping[str, str]) -> tuple[tuple[str, str], ...]:
    """What a cell ran on: its commit and every compared library's version."""
    if not versions:
        return ()
    return tuple((name, versions.get(name, NOT_RECORDED)) for name in COMPARED_VERSIONS)


def check_versions(cells: Mapping[str, Path], allow_mixed: bool = False) -> dict[str, Any]:
    """The versions a table's cells ran on; refuses cells of different ones.

    Args:
        cells: ``{"<env>/<method>/s<seed>": run directory}``.
        allow_mixed: tabulate cells of different commits or libraries anyway (the table
            then says so).

    Returns:
        ``{"mixed": bool, "versions": {what differs, in words: [cell names]}, "commit": the
        one commit, or None}``, for the table's JSON.

    Raises:
        ConfigError: the cells ran on different commits or libraries and ``allow_mixed`` is
            False; the sentence names what differs and each version's cells.
    """
    groups: dict[tuple[tuple[str, str], ...], list[str]] = {}
    for name, path in cells.items():
        groups.setdefault(_recorded(RunDir(path).read_versions()), []).append(name)
    differing = [
        field
        for field in COMPARED_VERSIONS
        if len({dict(key).get(field, NOT_RECORDED) for key in groups if key}) > 1
    ]
    described = {_describe(key, differing): names for key, names in groups.items()}
    mixed = len(groups) > 1
    if mixed and not allow_mixed:
        parts = [f"{what} ({_names(names)})" for what, names in described.items()]
        raise ConfigError(
            "These cells ran on different gapref commits or library versions and one table "
            f"cannot rank them: {'; '.join(parts)}. Re-run the odd cells on one commit, or "
            "pass --allow-mixed-versions to tabulate them anyway (the table then says so)."
        )
    commits = {dict(key).get("gapref_commit", NOT_RECORDED) for key in groups}
    commit = commits.pop() if len(commits) == 1 and () not in groups else None
    return {"mixed": mixed, "versions": described, "commit": commit}


def _describe(key: tuple[tuple[str, str], ...], fields: Sequence[str]) -> str:
    """A cell's versions in words, naming only the ``fields`` that differ in the table."""
    if not key:
        return "versions not recorded"
    recorded = dict(key)
    return ", ".join(f"{field} {recorded[field]}" for field in fields) or "the same versions"


def _names(names: Sequence[str], most: int = 4) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


# --------------------------------------------------------------------------------------
# The protocol table
# --------------------------------------------------------------------------------------


def _finished(cell: Mapping[str, Any]) -> dict[int, float]:
    """A row's final return per finished seed."""
    unfinished = set(cell.get("unfinished", []))
    return {
        int(seed): float(ret)
        for seed, ret in zip(cell["seeds"], cell["final_returns"], strict=True)
        if seed not in unfinished
    }


def _steps(cell: Mapping[str, Any], seeds: Sequence[int]) -> set[int]:
    return {int(cell["runs"][f"s{s}"]["steps_reached"]) for s in seeds}


def protocol(summary: Mapping[str, Any], versions: Mapping[str, Any]) -> dict[str, Any] | None:
    """The protocol's numbers for a grid's :func:`~gapref.experiments.aggregate.aggregate`.

    The seeds are those the reference row finished on every env; a row enters when it
    finished every one of them on every env of the grid, at the reference's steps, and is
    left out (with the reason) otherwise. None when the grid has no reference row.

    Returns:
        ``seeds``, ``envs``, ``reference`` (the row scores are shares of), ``default`` (the
        row the probability of improvement is against, or None when it is not in), ``versions``
        (:func:`check_versions`), ``bootstrap`` (reps, confidence, seed), ``rows``
        (``{method: {"iqm", "interval", "improvement", "improvement_interval", "per_env":
        {env: {"returns", "mean", "std", "share"}}}}``) and ``left_out`` (``{method:
        reason}``).
    """
    from gapref.experiments.targets import reference_of

    envs = list(summary["envs"])
    if not envs:
        return None
    references = {reference_of(summary["cells"][env]) for env in envs}
    reference = references.pop() if len(references) == 1 else None
    if reference is None or any(reference not in summary["cells"][env] for env in envs):
        return None
    seed_sets = [set(_finished(summary["cells"][env][reference])) for env in envs]
    seeds = sorted(set.intersection(*seed_sets))
    if not seeds:
        return None
    ref_steps = set().union(*(_steps(summary["cells"][env][reference], seeds) for env in envs))
    ref_means = {
        env: float(np.mean([_finished(summary["cells"][env][reference])[s] for s in seeds]))
        for env in envs
    }
    rows: dict[str, Any] = {}
    left_out: dict[str, str] = {}
    scores: dict[str, list[np.ndarray]] = {}
    for method in summary["methods"]:
        reason, per_env = None, {}
        for env in envs:
            cell = summary["cells"][env].get(method)
            if cell is None:
                reason = f"not run on {env}"
                break
            finished = _finished(cell)
            missing = [s for s in seeds if s not in finished]
            if missing:
                reason = f"seeds {', '.join(map(str, missing))} not finished on {env}"
                break
            if _steps(cell, seeds) != ref_steps:
                ran = ", ".join(map(str, sorted(_steps(cell, seeds))))
                want = ", ".join(map(str, sorted(ref_steps)))
                reason = f"ran {ran} steps on {env}, {reference} {want}"
                break
            returns = np.array([finished[s] for s in seeds])
            per_env[env] = {
                "returns": returns.tolist(),
                "mean": float(returns.mean()),
                "std": float(returns.std()),
                "share": float(returns.mean() / ref_means[env]) if ref_means[env] else None,
            }
        if reason is not None:
            left_out[method] = reason
            continue
        scores[method] = [np.asarray(per_env[env]["returns"]) / ref_means[env] for env in envs]
        rows[method] = iqm_with_interval(scores[method]) | {"per_env": per_env}
    default = PERSON_METHOD if PERSON_METHOD in scores else None
    for method, row in rows.items():
        if default is None or method == default:
            row["improvement"], row["improvement_interval"] = None, None
            continue
        row["improvement"] = probability_of_improvement(scores[method], scores[default])
        row["improvement_interval"] = list(
            bootstrap_interval(probability_of_improvement, scores[method], scores[default])
        )
    return {
        "seeds": seeds,
        "steps": sorted(ref_steps),
        "envs": envs,
        "reference": reference,
        "default": default,
        "versions": dict(versions),
        "bootstrap": {"reps": BOOTSTRAP_REPS, "confidence": CONFIDENCE, "seed": BOOTSTRAP_SEED},
        "rows": rows,
        "left_out": left_out,
    }


def _interval(low_high: Sequence[float] | None, digits: int = 2) -> str:
    if low_high is None:
        return ""
    return f" [{low_high[0]:.{digits}f}, {low_high[1]:.{digits}f}]"


def protocol_lines(result: Mapping[str, Any] | None) -> list[str]:
    """The table's protocol section: one line per row that follows it, then what was left out
    and why; [] without a reference row."""
    if result is None:
        return []
    envs, reference, default = result["envs"], result["reference"], result["default"]
    header = ["method", "IQM normalised score [95% CI]"]
    if default is not None:
        header.append(f"P(improves on {default}) [95% CI]")
    header += [f"{env}: mean ± std (share)" for env in envs]
    lines_rows = []
    for method, row in result["rows"].items():
        line = [method, f"{row['iqm']:.2f}{_interval(row['interval'])}"]
        if default is not None:
            line.append(
                "—"
                if row["improvement"] is None
                else f"{row['improvement']:.2f}{_interval(row['improvement_interval'])}"
            )
        for env in envs:
            cell = row["per_env"][env]
            share = "—" if cell["share"] is None else f"{cell['share']:.0%}"
            line.append(f"{cell['mean']:.1f} ± {cell['std']:.1f} ({share})")
        lines_rows.append(line)
    seeds = result["seeds"]
    versions = result["versions"]
    if versions.get("mixed"):
        kept = "**Cells of different commits or library versions** (--allow-mixed-versions): "
        kept += "; ".join(
            f"{what}: {_names(names)}" for what, names in versions["versions"].items()
        )
        kept += "."
    elif versions.get("commit") not in (None, NOT_RECORDED):
        kept = f"Every cell ran on gapref {versions['commit']} with the same libraries."
    else:
        kept = "The cells do not record their commit (they predate versions.json)."
    few = len(seeds) < MIN_SEEDS
    boot = result["bootstrap"]
    lines = [
        "## The protocol",
        "",
        f"Seeds {', '.join(map(str, seeds))} on every row, {', '.join(map(str, result['steps']))} "
        f"steps. A run's normalised score is its final return over {reference}'s mean on the "
        "same env and seeds; the IQM pools every env and seed of a row, with a "
        f"{boot['confidence']:.0%} stratified-bootstrap interval ({boot['reps']} resamples); "
        + (
            f"P(improves on {default}) is the probability that a seed of the row scores above "
            f"a seed of {default} on the same env, averaged over envs (0.5: no difference). "
            if default is not None
            else ""
        )
        + f"Mean ± population std of the final return per env, and its share of {reference}'s. "
        + kept,
        "",
    ]
    if few:
        lines += [
            f"Only {len(seeds)} seed{'s' if len(seeds) != 1 else ''} on every row: too few "
            f"to decide a default by ({MIN_SEEDS} needed).",
            "",
        ]
    lines += markdown_table(header, lines_rows) + [""]
    if result["left_out"]:
        lines += [
            "Left out (not on the protocol's seeds and steps): "
            + "; ".join(f"{m} ({why})" for m, why in result["left_out"].items())
            + ".",
            "",
        ]
    return lines
