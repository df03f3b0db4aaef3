"""The method search for a noisy person, as one table: every variant's final return per env.

Reads the grids ``benchmarks/robust_search.sh`` writes (one folder per variant, each with
``ENV/METHOD/sSEED`` cells) and prints, per env and variant: each seed's return at ``--at``
steps (the mean of its last 3 evaluations up to that step: a longer run, real-reward's at
100k say, is read at the search's length), their mean ± std, the share of the reference
variant's mean (the first one named), the reward model's agreement with the true
return (the mean over its fits and seeds), and, where labels were selected, the last fit's
precision and recall against the person's wrong labels. Unfinished cells are counted apart.

    python benchmarks/robust_search_table.py human-100=results/search50k \\
        rime=results/search50k-rime noise=results/search50k-noise \\
        oracle-100=results/search50k:oracle-100 [--seeds 3] [--envs Hopper-v5,...] \\
        [--name robust_search50k]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.experiments.aggregate import cell_summary
from gapref.metrics import DENOISE_PRECISION, DENOISE_RECALL, EVAL_MEAN
from gapref.rundir import RunDir

WINDOW = 3
LATE = 64  # env steps an evaluation may come after the step it was due at

ENVS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5")


def variant_cells(spec: str) -> tuple[str, Path, str]:
    """``name=folder[:method]`` (method: human-100 unless given)."""
    name, _, where = spec.partition("=")
    folder, _, method = where.partition(":")
    if not name or not folder:
        raise SystemExit(f"{spec!r} is not accepted; write name=folder or name=folder:method")
    return name, Path(folder), method or "human-100"


def return_at(cell: Path, step: int) -> float | None:
    """The mean of the last :data:`WINDOW` evaluations at or before ``step`` (an evaluation
    due at 50,000 comes a vector step late, at 50,004 with 6 env copies); None if the run
    has not reached ``step``."""
    rows = RunDir(cell).read_metrics()
    if max((int(r["step"]) for r in rows), default=0) < step:
        return None
    late = step + LATE
    values = [float(r[EVAL_MEAN]) for r in rows if EVAL_MEAN in r and int(r["step"]) <= late]
    return float(np.mean(values[-WINDOW:])) if values else None


def last_selection(cell: Path, step: int) -> tuple[float | None, float] | None:
    """The last fit's precision and recall of the person's wrong labels; precision None
    where that fit set no label aside (the discriminator's flags, under gan-50)."""
    rows = [
        r for r in RunDir(cell).read_metrics() if DENOISE_PRECISION in r and int(r["step"]) <= step
    ]
    if not rows:
        return None
    precision = rows[-1][DENOISE_PRECISION]
    return None if precision is None else float(precision), float(rows[-1][DENOISE_RECALL])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("variants", nargs="+", help="name=folder[:method]")
    parser.add_argument("--at", type=int, default=50_000, help="env steps to read each run at")
    parser.add_argument("--name", default="robust_search50k")
    parser.add_argument(
        "--seeds", type=int, default=3, help="read seeds 0 to this - 1 (the grid's 3)"
    )
    parser.add_argument("--envs", default=",".join(ENVS), help="comma-separated env ids")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error(f"--seeds {args.seeds} is too few; it must be an integer >= 1")
    envs = [e for e in args.envs.split(",") if e]
    if unknown := [e for e in envs if e not in ENVS]:
        parser.error(f"--envs {','.join(unknown)} is not accepted; use {', '.join(ENVS)}")
    wanted = {f"s{k}" for k in range(args.seeds)}
    table: dict[str, dict[str, object]] = {}
    lines = [
        f"| env | variant | return at {args.at:,} steps, per seed | mean ± std | "
        f"share of {variant_cells(args.variants[0])[0]}'s | reward vs true return |"
        " last fit's precision / recall | unfinished |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for env in envs:
        reference = None
        for spec in args.variants:
            name, folder, method = variant_cells(spec)
            seeds = sorted(c for c in (folder / env / method).glob("s*") if c.name in wanted)
            if not seeds:
                continue
            done, unfinished = {}, []
            accuracy: list[float] = []
            selection: list[tuple[float | None, float]] = []
            for cell in seeds:
                value = return_at(cell, args.at)
                if value is None:
                    unfinished.append(cell.name)
                    continue
                summary = cell_summary(cell)
                done[cell.name] = value
                if summary["reward_accuracy"] is not None:
                    accuracy.append(summary["reward_accuracy"])
                chosen = last_selection(cell, args.at)
                if chosen is not None:
                    selection.append(chosen)
            finals = np.array(list(done.values()), float)
            per_seed = ", ".join(f"{v:.1f}" for v in finals) or "—"
            mean = f"{finals.mean():.1f} ± {finals.std():.1f}" if len(finals) else "—"
            if reference is None and len(finals):
                reference = float(finals.mean())
            share = f"{finals.mean() / reference:.0%}" if reference and len(finals) else "—"
            acc = f"{np.mean(accuracy):.2f}" if accuracy else "—"
            sel = (
                ", ".join(f"{'—' if p is None else f'{p:.2f}'} / {r:.2f}" for p, r in selection)
                or "—"
            )
            lines.append(
                f"| {env} | {name} | {per_seed} | {mean} | {share} | {acc} | {sel} | "
                f"{', '.join(unfinished) or '—'} |"
            )
            table.setdefault(env, {})[name] = {
                "finals": done,
                "unfinished": unfinished,
                "reward_accuracy": float(np.mean(accuracy)) if accuracy else None,
                "selection": selection,
            }
    print("\n".join(lines))
    settings = {"variants": args.variants, "at": args.at, "seeds": args.seeds, "envs": envs}
    save(args.name, settings | {"table": table, "markdown": lines})


if __name__ == "__main__":
    main()
