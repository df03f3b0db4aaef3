"""Can the discriminator find the person's mistakes? Flags judged by the network that learned
the labels, against flags from its cross-validation folds, scored against the true return.

A GAN-assisted run flags the person's labels that the calibrated discriminator confidently
contradicts (``flagged_labels.json``, ``--flagged-weight`` down-weights them in the reward
fit). This reads finished runs' preference stores (read-only; any run with a simulated
person, with or without a discriminator), takes every decided label of the person, and fits
a discriminator on them as a run's last fit would (gapref's defaults, ``--fits`` seeds).
It scores two ways of flagging at several thresholds: by the final network, which has been
trained on the very labels it judges, and by each label's out-of-fold q from the fit's
cross-validation (``DiscriminatorFit.out_of_fold_q``). A label is a mistake when it orders
the pair against the true return (pairs of equal return left out). Per way and threshold:
flags, precision (the share of flags that are mistakes), recall (the share of mistakes
flagged) and the person's error rate among the labels left once the flagged are dropped.

    python benchmarks/flagged_labels.py results/grid100k/Hopper-v5/human-345/s2 [...] \\
        [--fits 3] [--name flagged_labels]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]
from label_noise import labeled_with_truth, take  # type: ignore[import-not-found]

from gapref.preference.discriminator import Discriminator
from gapref.types import LabeledPairs

THRESHOLDS = (0.7, 0.8, 0.9)


def person_labels(run_dir: Path) -> tuple[LabeledPairs, np.ndarray, int]:
    """The person's decided labels (pairs of equal true return left out), whether each is a
    mistake, and how many "equal" answers the person gave."""
    data, diff = labeled_with_truth(run_dir)
    keep = np.flatnonzero((data.p != 0.5) & (diff != 0))
    subset = take(data, keep)
    mistakes = (subset.p > 0.5) != (diff[keep] > 0)
    return subset, mistakes, int(np.sum(data.p == 0.5))


def score(flagged: np.ndarray, mistakes: np.ndarray) -> dict[str, float]:
    n = int(flagged.sum())
    left = ~flagged
    return {
        "flags": n,
        "precision": float(mistakes[flagged].mean()) if n else float("nan"),
        "recall": float(flagged[mistakes].mean()) if mistakes.any() else float("nan"),
        "error_rate_left": float(mistakes[left].mean()) if left.any() else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    parser.add_argument("--fits", type=int, default=3, help="discriminator fits (seeds) a run")
    parser.add_argument("--name", default="flagged_labels", help="results file name")
    args = parser.parse_args()
    if args.fits <= 0:
        parser.error(f"--fits {args.fits} must be a positive integer")
    out: dict[str, object] = {"thresholds": list(THRESHOLDS), "fits": args.fits}
    for run in args.runs:
        data, mistakes, equal = person_labels(run)
        rows: dict[str, list[dict[str, float]]] = {}
        for seed in range(args.fits):
            rng = np.random.default_rng(seed)
            disc = Discriminator(data.obs1.shape[-1], data.act1.shape[-1], seed=seed)
            fit = disc.fit(data, rng)
            position = {int(q): i for i, q in enumerate(data.query_ids)}
            for t in THRESHOLDS:
                for way, q in (("final network", None), ("out of fold", fit.out_of_fold_q)):
                    flagged = np.zeros(len(data), dtype=bool)
                    for qid, _, _ in disc.confident_contradictions(data, t, q=q):
                        flagged[position[qid]] = True
                    rows.setdefault(f"{way} at {t}", []).append(score(flagged, mistakes))
        summary = {
            key: {m: float(np.nanmean([r[m] for r in runs])) for m in runs[0]}
            for key, runs in rows.items()
        }
        out[str(run)] = {
            "labels": len(data),
            "mistakes": int(mistakes.sum()),
            "equal_answers": equal,
            "ways": summary,
        }
        print(
            f"{run}: {len(data)} decided labels, {int(mistakes.sum())} against the true return "
            f"({mistakes.mean():.1%}), {equal} 'equal' answers"
        )
        for key, row in summary.items():
            print(
                f"  {key:>22}: {row['flags']:5.1f} flags, precision {row['precision']:.2f}, "
                f"recall {row['recall']:.2f}, error rate left {row['error_rate_left']:.1%}"
            )
    print(f"saved {save(args.name, out)}")


if __name__ == "__main__":
    main()
