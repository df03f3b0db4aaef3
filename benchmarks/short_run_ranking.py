"""Does a short run rank the methods as the full run does? From a finished grid's curves.

For each env of a grid and each step in ``--at``: every method's return at that step (the mean
of its evaluations in the window of 3 ending there, then the mean over seeds) beside its final
return (the mean of its last 3 evaluations, then over seeds), and the Spearman rank correlation
between the two orders of the methods. A method search may stop its runs at a step whose
ranking correlates well with the final one; where it does not, it must run them to the end.

    python benchmarks/short_run_ranking.py benchmarks/results/grid100k [--at 30000,50000] \\
        [--name grid100k/short_run_ranking]

Several grids pool their methods, each named <method>@<grid folder> (e.g. the one-variant
grids of a search: ``benchmarks/results/robust100k benchmarks/results/robust100k-*``); the
methods' seeds then may differ, and each method's mean is over its own. Beside the methods'
order, the cells' own: Spearman's ρ between every run's return at the step and its final
return (how well a short run predicts its own end, whatever the method).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.metrics import EVAL_MEAN
from gapref.rundir import read_metrics

WINDOW = 3


def evals(cell: Path) -> list[tuple[int, float]]:
    rows = read_metrics(cell / "metrics.jsonl")
    return [(int(row["step"]), float(row[EVAL_MEAN])) for row in rows if EVAL_MEAN in row]


def at_step(curve: list[tuple[int, float]], step: int) -> float:
    """The mean of the last :data:`WINDOW` evaluations at or before ``step``."""
    before = [value for s, value in curve if s <= step][-WINDOW:]
    return float(np.mean(before)) if before else float("nan")


def final_return(curve: list[tuple[int, float]]) -> float:
    """The mean of the last :data:`WINDOW` evaluations: the run's final return."""
    return float(np.mean([value for _, value in curve[-WINDOW:]]))


def ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x)
    out = np.empty(len(x))
    out[order] = np.arange(len(x))
    return out


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def pooled(grids: list[Path]) -> dict[str, dict[str, list[list[tuple[int, float]]]]]:
    """Every env's methods' curves (one a finished or running cell), over ``grids``."""
    out: dict[str, dict[str, list[list[tuple[int, float]]]]] = {}
    for grid in (g for g in grids if g.is_dir()):  # a shell glob may name files beside them
        for env_dir in sorted(p for p in grid.iterdir() if p.is_dir()):
            for method_dir in sorted(p for p in env_dir.iterdir() if p.is_dir()):
                cells = sorted(c for c in method_dir.glob("s*") if (c / "metrics.jsonl").is_file())
                if not cells:
                    continue
                name = method_dir.name if len(grids) == 1 else f"{method_dir.name}@{grid.name}"
                out.setdefault(env_dir.name, {})[name] = [evals(c) for c in cells]
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("grid", type=Path, nargs="+")
    parser.add_argument("--at", default="30000,50000")
    parser.add_argument("--name", default=None)
    args = parser.parse_args()
    try:
        steps = [int(s) for s in args.at.split(",")]
    except ValueError:
        parser.error(f"--at {args.at!r} is not accepted; give steps as integers, e.g. 30000,50000")
    results: dict[str, object] = {"grids": [str(g) for g in args.grid], "at": steps}
    for env, curves in pooled(args.grid).items():
        methods = sorted(curves)
        final = np.array([np.mean([final_return(c) for c in curves[m]]) for m in methods])
        row: dict[str, object] = {"methods": methods, "final": final.round(1).tolist()}
        runs = [c for m in methods for c in curves[m]]
        runs_final = np.array([final_return(c) for c in runs])
        print(
            f"{env}: final "
            + ", ".join(f"{m} {f:.0f}" for m, f in zip(methods, final, strict=True))
        )
        for step in steps:
            short = np.array([np.mean([at_step(c, step) for c in curves[m]]) for m in methods])
            rho = spearman(short, final)
            own = spearman(np.array([at_step(c, step) for c in runs]), runs_final)
            row[str(step)] = {
                "returns": short.round(1).tolist(),
                "spearman": round(rho, 3),
                "cells_spearman": round(own, 3),
            }
            print(
                f"  at {step}: Spearman {rho:.2f} with the final order, {own:.2f} over its "
                f"{len(runs)} runs; "
                + ", ".join(f"{m} {s:.0f}" for m, s in zip(methods, short, strict=True))
            )
        results[env] = row
    name = args.name or f"{args.grid[0].name}/short_run_ranking"
    print(f"written: {save(name, results)}")


if __name__ == "__main__":
    main()
