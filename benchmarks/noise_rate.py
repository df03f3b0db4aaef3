"""Which share of random answers ε the noise-aware likelihood should assume: reward fits on
finished runs' labeled pairs at several ε, scored on held-out pairs against the true return.

``--reward-label-noise ε`` fits P̂ = (1 − ε) σ(R̂1 − R̂2) + ε/2 (Christiano et al. 2017): a
share ε of the answers is taken as a coin toss, so a person who orders a pair against its
true return a share m of the time is ε = 2m. The committed grids use ε = 0.1; the simulated
person's wrong share is ~0.11 (``benchmarks/label_agreement.py``), so ε = 2m is ~0.22. This
reads each run's preference store (read-only), splits its person-labeled pairs into
``--splits`` folds, and for each fold fits gapref's reward model (its defaults) on the other
folds' pairs once per ε of ``--eps``, and once at ``measured``: 2 × the wrong share of the
training folds' decided answers, which only a simulated person's run can know and which a
real person's agreement with itself (answers to a pair asked twice) could only estimate.
Each fit is scored on the held-out fold's pairs of unequal true return: the share its
ensemble mean orders as the true return does. Every ε sees the same folds, so the
comparison is paired; the table gives each ε's mean over every run's folds and its paired
difference from ε = 0.1.

    python benchmarks/noise_rate.py results/robust100k-reward-label-noise-0-1/*/human-100/s[012] \\
        [--splits 5] [--eps 0 0.05 0.1 0.2 0.3] [--name noise_rate]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]
from label_noise import agreement, fit, labeled_with_truth, take  # type: ignore[import-not-found]

BASELINE = 0.1


def wrong_share(p: np.ndarray, diff: np.ndarray) -> float:
    """The share of decided answers (p 0 or 1, unequal true return) against the true order."""
    decided = (p != 0.5) & (diff != 0)
    if not decided.any():
        return 0.0
    return float(np.mean((p[decided] > 0.5) != (diff[decided] > 0)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished runs with a simulated person")
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3])
    parser.add_argument("--name", default="noise_rate", help="results file name")
    args = parser.parse_args()
    if args.splits < 2:
        parser.error(f"--splits {args.splits} is too few; it must be an integer >= 2")
    if bad := [e for e in args.eps if not 0 <= e < 1]:
        parser.error(f"--eps {bad[0]} must lie in [0, 1)")
    if BASELINE not in args.eps:
        parser.error(f"--eps must include {BASELINE}, the committed grids' ε")
    names = [f"{e:g}" for e in args.eps] + ["measured"]
    scores: dict[str, list[float]] = {name: [] for name in names}
    measured: list[float] = []
    per_run = {}
    for run in args.runs:
        data, diff = labeled_with_truth(run)
        folds = np.array_split(np.random.default_rng(0).permutation(len(data)), args.splits)
        run_scores: dict[str, list[float]] = {name: [] for name in names}
        for k, held in enumerate(folds):
            train = np.sort(np.concatenate([f for j, f in enumerate(folds) if j != k]))
            labels, test = take(data, train), take(data, held)
            m = wrong_share(data.p[train], diff[train])
            measured.append(2 * m)
            for name, eps in zip(names, [*args.eps, min(2 * m, 0.99)], strict=True):
                score = agreement(fit(labels, k, eps), test, diff[held])
                run_scores[name].append(score)
                scores[name].append(score)
            print(
                f"{run} fold {k} (2m = {2 * m:.2f}): "
                + ", ".join(f"{name} {run_scores[name][-1]:.3f}" for name in names),
                flush=True,
            )
        per_run[str(run)] = {name: float(np.mean(v)) for name, v in run_scores.items()}
    base = np.array(scores[f"{BASELINE:g}"])
    rows = {}
    for name in names:
        v = np.array(scores[name])
        d = v - base
        rows[name] = {
            "mean": float(v.mean()),
            "std": float(v.std()),
            "diff_from_0.1": float(d.mean()),
            "diff_sem": float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0,
            "folds": len(v),
        }
        print(
            f"ε {name:>8}: {v.mean():.3f} ± {v.std():.3f} held-out agreement; "
            f"{d.mean():+.3f} ± {rows[name]['diff_sem']:.3f} (sem) against ε = 0.1"
        )
    settings = {
        "splits": args.splits,
        "eps": args.eps,
        "measured_eps_mean": float(np.mean(measured)),
    }
    result = {"runs": [str(r) for r in args.runs], "settings": settings, "rows": rows}
    print(f"saved {save(args.name, result | {'per_run': per_run})}")


if __name__ == "__main__":
    main()
