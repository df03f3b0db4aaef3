"""The method search for a noisy person, as one table: every variant's final return per env.

Reads the grids ``benchmarks/robust_search.sh`` writes (one folder per variant, each with
``ENV/METHOD/sSEED`` cells) and prints, per env and variant: each seed's final return (the
mean of its last 3 evaluations), their mean ± std, the reward model's agreement with the true
return (the mean over its fits and seeds), and, where labels were selected, the last fit's
precision and recall against the person's wrong labels. Unfinished cells are counted apart.

    python benchmarks/robust_search_table.py human-100=results/search50k \\
        rime=results/search50k-rime noise=results/search50k-noise \\
        oracle-100=results/search50k:oracle-100 [--name robust_search50k]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.experiments.aggregate import cell_summary
from gapref.metrics import DENOISE_PRECISION, DENOISE_RECALL
from gapref.rundir import RunDir

ENVS = ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5")


def variant_cells(spec: str) -> tuple[str, Path, str]:
    """``name=folder[:method]`` (method: human-100 unless given)."""
    name, _, where = spec.partition("=")
    folder, _, method = where.partition(":")
    if not name or not folder:
        raise SystemExit(f"{spec!r} is not accepted; write name=folder or name=folder:method")
    return name, Path(folder), method or "human-100"


def last_selection(cell: Path) -> tuple[float, float] | None:
    rows = [r for r in RunDir(cell).read_metrics() if DENOISE_PRECISION in r]
    if not rows:
        return None
    return float(rows[-1][DENOISE_PRECISION]), float(rows[-1][DENOISE_RECALL])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("variants", nargs="+", help="name=folder[:method]")
    parser.add_argument("--name", default="robust_search50k")
    args = parser.parse_args()
    table: dict[str, dict[str, object]] = {}
    lines = [
        "| env | variant | final return per seed | mean ± std | reward vs true return |"
        " last fit's precision / recall | unfinished |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for env in ENVS:
        for spec in args.variants:
            name, folder, method = variant_cells(spec)
            seeds = sorted((folder / env / method).glob("s*"))
            if not seeds:
                continue
            done, unfinished, accuracy, selection = {}, [], [], []
            for cell in seeds:
                summary = cell_summary(cell)
                if not summary["done"]:
                    unfinished.append(cell.name)
                    continue
                done[cell.name] = summary["final_return"]
                if summary["reward_accuracy"] is not None:
                    accuracy.append(summary["reward_accuracy"])
                chosen = last_selection(cell)
                if chosen is not None:
                    selection.append(chosen)
            finals = np.array(list(done.values()), float)
            per_seed = ", ".join(f"{v:.1f}" for v in finals) or "—"
            mean = f"{finals.mean():.1f} ± {finals.std():.1f}" if len(finals) else "—"
            acc = f"{np.mean(accuracy):.2f}" if accuracy else "—"
            sel = ", ".join(f"{p:.2f} / {r:.2f}" for p, r in selection) if selection else "—"
            lines.append(
                f"| {env} | {name} | {per_seed} | {mean} | {acc} | {sel} | "
                f"{', '.join(unfinished) or '—'} |"
            )
            table.setdefault(env, {})[name] = {
                "finals": done,
                "unfinished": unfinished,
                "reward_accuracy": float(np.mean(accuracy)) if accuracy else None,
                "selection": selection,
            }
    print("\n".join(lines))
    save(args.name, {"variants": args.variants, "table": table, "markdown": lines})


if __name__ == "__main__":
    main()
