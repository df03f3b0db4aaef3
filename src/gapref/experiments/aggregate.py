"""A grid of runs as the paper's Table 1, Fig. 2 and Fig. 3, read only from the runs' files.

A grid is a folder of ordinary run directories laid out as ``<grid>/<env>/<method>/s<seed>/``
(``gapref reproduce`` writes one). Everything here reads only their ``metrics.jsonl`` files,
so a grid can be tabulated and plotted again at any time, also while some cells still run.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gapref.experiments.gan_section import discriminator_answers
from gapref.experiments.markdown import markdown_table
from gapref.experiments.plots import plot_curves, plot_gan_tests, series
from gapref.experiments.protocol import check_versions, protocol, protocol_lines
from gapref.experiments.report import label_counts
from gapref.experiments.reward_section import reward_fit
from gapref.experiments.reward_section import table_lines as reward_table_lines
from gapref.experiments.targets import (
    gan_test_after_trust,
    targets_lines,
    time_saved,
    verdict_lines,
)
from gapref.metrics import (
    DONE,
    EVAL_ENV_MEAN,
    EVAL_LENGTH,
    EVAL_MEAN,
    EVAL_MEASURE,
    HUMAN_SECONDS,
    run_seconds,
)
from gapref.presets import METHODS
from gapref.rundir import RunDir, env_dir_name
from gapref.types import HUMAN_SOURCES

#: Evaluations averaged into a run's final true return: one evaluation of 5 episodes is
#: noisy, and the paper's curves are read off at their ends, not at one point.
FINAL_RETURN_WINDOW = 3

#: The paper's environments, in its column order (Swimmer, Hopper, Cheetah, Ant), as -v5 ids.
PAPER_ENVS = ("Swimmer-v5", "Hopper-v5", "HalfCheetah-v5", "Ant-v5")

CHRISTIANO_ROW = "christiano (paper's citation)"


def _paper_row(swimmer: int, hopper: int, cheetah: int, ant: int) -> dict[str, int]:
    return dict(zip(PAPER_ENVS, (swimmer, hopper, cheetah, ant), strict=True))


#: Zhan, Tao and Cao, Table 1: final true return per method (rows) and env (columns), as
#: printed; the last row is the paper's citation of Christiano et al. (2017), not a run.
PAPER_TABLE1: dict[str, dict[str, int]] = {
    "real-reward": _paper_row(88, 3322, 1882, 8),
    "synthetic-175": _paper_row(140, 4063, 5514, 617),
    "human-175": _paper_row(107, 1462, 1158, -128),
    "human-345": _paper_row(140, 2758, 2712, 292),
    "gan-50": _paper_row(167, 3961, 3485, 808),
    "gan-175": _paper_row(131, 4124, 8238, 878),
    CHRISTIANO_ROW: _paper_row(100, 3900, 5600, -100),
}

#: How the paper names its rows.
PAPER_NAMES = {
    "real-reward": "Real Reward",
    "synthetic-175": "Synthetic-175",
    "human-175": "Human-175",
    "human-345": "Human-345",
    "gan-50": "GAN-assisted-50",
    "gan-175": "GAN-assisted-175",
    CHRISTIANO_ROW: "Christiano et al. (2017), as the paper cites it",
}

PAPER_HEADING = "The paper's numbers (Zhan, Tao and Cao, Table 1), for comparison — not ours"

_SEED_DIR = re.compile(r"s(\d+)")


# --------------------------------------------------------------------------------------
# Numbers
# --------------------------------------------------------------------------------------


def cell_summary(run_dir: Path, window: int = FINAL_RETURN_WINDOW) -> dict[str, Any]:
    """What one run of the grid contributes to the table.

    Args:
        run_dir: a run directory holding ``metrics.jsonl``.
        window: evaluations averaged into the final return (the final-return window).

    Returns:
        ``final_return`` (mean of the last ``window`` evaluations' ``eval/return_mean``; None
        without any), ``final_length`` (their ``eval/length_mean``, likewise),
        ``best_return`` (None likewise), ``evaluations`` (how many), ``steps_reached``,
        ``human_labels`` (human + simulated_human, from the last feedback row),
        ``discriminator_labels``, ``human_hours`` (``feedback/human_seconds`` / 3600),
        ``time_saved`` and ``gan_test`` (:mod:`gapref.experiments.targets`),
        ``reward_accuracy``, ``policy_accuracy``, ``policy_rank_corr`` and
        ``learned_true_corr`` (the reward model against the true return on fresh pairs and
        where the policy goes, :func:`gapref.experiments.reward_section.reward_fit`; None
        without one), ``wall_hours`` (the wall time of
        its processes, :func:`gapref.metrics.run_seconds`), ``answers`` (how right the
        discriminator's answers were, :func:`gapref.experiments.gan_section.discriminator_answers`)
        ``final_measure`` and ``final_env_return`` (a behaviour's success measure and the env's
        own return over the same evaluations; None for a run on the env's reward) and
        ``done`` (the run logged its final ``done`` row).

    Raises:
        FileNotFoundError, ValueError: as :func:`gapref.rundir.read_metrics`.
    """
    if window <= 0:
        raise ValueError(f"The final-return window must be a positive integer, got {window}.")
    rows = RunDir(run_dir).read_metrics()
    _, returns = series(rows, EVAL_MEAN)
    _, lengths = series(rows, EVAL_LENGTH)
    _, measures = series(rows, EVAL_MEASURE)
    _, env_returns = series(rows, EVAL_ENV_MEAN)
    _, counts = label_counts(rows)
    _, human_seconds = series(rows, HUMAN_SECONDS)
    human = sum(counts[source] for source in HUMAN_SOURCES)
    return {
        "final_return": float(np.mean(returns[-window:])) if len(returns) else None,
        "final_length": float(np.mean(lengths[-window:])) if len(lengths) else None,
        "final_measure": float(np.mean(measures[-window:])) if len(measures) else None,
        "final_env_return": float(np.mean(env_returns[-window:])) if len(env_returns) else None,
        "best_return": float(returns.max()) if len(returns) else None,
        "evaluations": len(returns),
        "steps_reached": max((int(row["step"]) for row in rows), default=0),
        "human_labels": human,
        "discriminator_labels": counts["discriminator"],
        "human_hours": float(human_seconds[-1]) / 3600 if len(human_seconds) else 0.0,
        "time_saved": time_saved(human, counts["discriminator"]),
        "gan_test": gan_test_after_trust(rows),
        **reward_fit(rows, window),
        "answers": discriminator_answers(rows),
        "wall_hours": run_seconds(rows)[0] / 3600,
        "done": any(row.get(DONE) is True for row in rows),
    }


def _order(names: Sequence[str], known: Sequence[str]) -> list[str]:
    """``names`` with the ``known`` ones first in their order, the rest sorted after them."""
    return [n for n in known if n in names] + sorted(n for n in names if n not in known)


def find_cells(grid_dir: Path) -> dict[str, dict[str, dict[int, Path]]]:
    """The run directories of a grid: ``{env: {method: {seed: path}}}``.

    A cell counts once it has written ``metrics.jsonl``; other folders are ignored.
    """
    found: dict[str, dict[str, dict[int, Path]]] = {}
    for metrics in Path(grid_dir).glob("*/*/s*/metrics.jsonl"):
        cell = metrics.parent
        match = _SEED_DIR.fullmatch(cell.name)
        if match is None:
            continue
        # The env's id, as the cell's config says it (its directory's name has no slash).
        env, method = RunDir(cell).saved_env() or cell.parent.parent.name, cell.parent.name
        found.setdefault(env, {}).setdefault(method, {})[int(match.group(1))] = cell
    return {
        env: {
            method: dict(sorted(found[env][method].items()))
            for method in _order(list(found[env]), list(METHODS))
        }
        for env in _order(list(found), PAPER_ENVS)
    }


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def aggregate(grid_dir: Path, window: int = FINAL_RETURN_WINDOW) -> dict[str, Any]:
    """Table 1's numbers for a grid: per (env, method), the final return over seeds.

    Returns:
        A JSON-ready dict: ``window``; ``envs`` and ``methods`` (table order); ``cells``:
        ``{env: {method: {...}}}`` with ``final_return_mean`` and ``final_return_std``
        (population std over the seeds that have evaluated; None when none has),
        ``final_returns``, ``seeds`` (those seeds), ``seeds_without_eval``, ``unfinished``
        (seeds not done), ``human_labels_mean``, ``discriminator_labels_mean``,
        ``human_hours_mean`` (over every seed) and ``runs`` (each seed's
        :func:`cell_summary`, keyed ``s<seed>``); ``per_method``: ``{method:
        {"runs", "human_labels_mean", "human_hours_mean", "wall_hours_mean"}}`` over every env
        and seed.
    """
    grid = find_cells(grid_dir)
    cells: dict[str, dict[str, Any]] = {}
    per_run: dict[str, list[dict[str, Any]]] = {}
    for env, methods in grid.items():
        cells[env] = {}
        for method, seeds in methods.items():
            runs = {seed: cell_summary(path, window) for seed, path in seeds.items()}
            per_run.setdefault(method, []).extend(runs.values())
            evaluated = {
                s: r["final_return"] for s, r in runs.items() if r["final_return"] is not None
            }
            finals = list(evaluated.values())
            cells[env][method] = {
                "final_return_mean": _mean(finals),
                "final_return_std": float(np.std(finals)) if finals else None,
                "final_returns": finals,
                "seeds": list(evaluated),
                "seeds_without_eval": [s for s in runs if s not in evaluated],
                "unfinished": [s for s, r in runs.items() if not r["done"]],
                "human_labels_mean": _mean([r["human_labels"] for r in runs.values()]),
                "discriminator_labels_mean": _mean(
                    [r["discriminator_labels"] for r in runs.values()]
                ),
                "human_hours_mean": _mean([r["human_hours"] for r in runs.values()]),
                "final_measure_mean": _mean(
                    [r["final_measure"] for r in runs.values() if r["final_measure"] is not None]
                ),
                "runs": {f"s{s}": r for s, r in runs.items()},
            }
    methods_order = _order(list(per_run), list(METHODS))
    per_method = {
        method: {
            "runs": len(per_run[method]),
            "human_labels_mean": _mean([r["human_labels"] for r in per_run[method]]),
            "human_hours_mean": _mean([r["human_hours"] for r in per_run[method]]),
            "wall_hours_mean": _mean([r["wall_hours"] for r in per_run[method]]),
        }
        for method in methods_order
    }
    return {
        "window": window,
        "envs": list(cells),
        "methods": methods_order,
        "cells": cells,
        "per_method": per_method,
    }


# --------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------
# The table
# --------------------------------------------------------------------------------------


def _number(value: float | None, digits: int = 1) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _count(value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:,.0f}" if float(value).is_integer() else f"{value:,.1f}"


def format_cell(cell: Mapping[str, Any] | None) -> str:
    """A Table 1 cell: ``"mean ± std (n seeds)"``, noting seeds that have not finished."""
    if cell is None or cell["final_return_mean"] is None:
        return "—"
    n = len(cell["seeds"])
    text = f"{cell['final_return_mean']:.1f} ± {cell['final_return_std']:.1f} "
    text += f"({n} seed{'s' if n != 1 else ''}"
    unfinished = len(cell["unfinished"])
    return text + (f", {unfinished} unfinished)" if unfinished else ")")


def table_lines(summary: Mapping[str, Any]) -> list[str]:
    """``table.md``: our Table 1, then the paper's under a heading that says it is not ours."""
    envs, methods = summary["envs"], summary["methods"]
    ours = [
        [
            method,
            *(format_cell(summary["cells"][env].get(method)) for env in envs),
            _count(summary["per_method"][method]["human_labels_mean"]),
            _number(summary["per_method"][method]["human_hours_mean"], 2),
            _number(summary["per_method"][method]["wall_hours_mean"], 2),
        ]
        for method in methods
    ]
    header = ["method", *envs, "human labels", "human hours", "wall hours a run"]
    window = summary["window"]
    lines = [
        "# Table 1, reproduced",
        "",
        *protocol_lines(summary.get("protocol")),
        "## Every cell",
        "",
        f"Final true return: the mean `eval/return_mean` of each run's last {window} "
        "evaluations (the final-return window), then mean ± population std over seeds. "
        "Human labels (human + simulated human), human hours and wall hours (the run's "
        "processes, a resumed run's summed): the mean per run over every env and seed of the "
        "method.",
        "",
        *markdown_table(header, ours),
        "",
        *_measure_lines(summary),
        *reward_table_lines(summary),
        f"## {PAPER_HEADING}",
        "",
        "Final true return after training, as printed in the paper; its columns Swimmer, "
        "Hopper, Cheetah and Ant are matched to the -v5 envs we run. The last row is the "
        "paper's citation of Christiano et al. (2017), not a run of the paper's.",
        "",
    ]
    paper = [
        [
            PAPER_NAMES[key] + ("" if key == CHRISTIANO_ROW else f" ({key})"),
            *(str(row[env]) for env in PAPER_ENVS),
        ]
        for key, row in PAPER_TABLE1.items()
    ]
    targets = targets_lines(summary) + verdict_lines(summary)
    return lines + [*markdown_table(["method", *PAPER_ENVS], paper), "", *targets]


def _measure_lines(summary: Mapping[str, Any]) -> list[str]:
    """A behaviour grid's success measure (``--extra behaviour=...``), per method and env:
    the mean over seeds of each run's final measure; [] for a grid on the envs' rewards."""
    envs, methods = summary["envs"], summary["methods"]
    cells = summary["cells"]
    if not any(
        (cells[env].get(m) or {}).get("final_measure_mean") is not None
        for env in envs
        for m in methods
    ):
        return []
    rows = []
    for method in methods:
        measures = [(cells[env].get(method) or {}).get("final_measure_mean") for env in envs]
        rows.append([method, *(_number(m, 2) for m in measures)])
    return [
        "## The behaviour's success measure",
        "",
        "The return above is the behaviour's score; its success measure (flips, metres, "
        "seconds: docs/behaviours.md), the mean over the same evaluations, then over seeds:",
        "",
        *markdown_table(["method", *envs], rows),
        "",
    ]


def _json_safe(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def write_outputs(
    grid_dir: Path, window: int = FINAL_RETURN_WINDOW, allow_mixed_versions: bool = False
) -> list[Path]:
    """Write ``table.md``, ``summary.json`` and the plots of a grid into ``grid_dir``.

    ``summary.json`` holds :func:`aggregate`'s numbers (every number in the table), the
    protocol's (:func:`gapref.experiments.protocol.protocol`: its seeds, commit, IQMs and
    intervals) and the paper's Table 1; ``curves_<env>.png`` is Fig. 2 for each env,
    ``gan_test_<env>.png`` Fig. 3 for each env where a method logged the GAN-test.

    Returns:
        The paths written, the table first.

    Raises:
        ConfigError: the cells ran on different gapref commits or library versions and
            ``allow_mixed_versions`` is False (nothing is written).
    """
    grid_dir = Path(grid_dir)
    found = find_cells(grid_dir)
    versions = check_versions(
        {
            f"{env}/{method}/s{seed}": path
            for env, methods in found.items()
            for method, seeds in methods.items()
            for seed, path in seeds.items()
        },
        allow_mixed_versions,
    )
    summary = aggregate(grid_dir, window)
    summary["protocol"] = protocol(summary, versions)
    table = grid_dir / "table.md"
    table.write_text("\n".join(table_lines(summary)), encoding="utf-8")
    numbers = grid_dir / "summary.json"
    payload = summary | {"paper_table1": PAPER_TABLE1, "paper_names": PAPER_NAMES}
    numbers.write_text(json.dumps(_json_safe(payload), indent=2) + "\n", encoding="utf-8")
    written = [table, numbers]
    for env, methods in found.items():
        name = env_dir_name(env)
        written.append(plot_curves(env, methods, grid_dir / f"curves_{name}.png"))
        gan = plot_gan_tests(env, methods, grid_dir / f"gan_test_{name}.png")
        if gan is not None:
            written.append(gan)
    return written
