"""What the person's noise costs the reward model, part by part, and what dropping the
discriminator's flags gives back: reward fits on one run's labeled pairs, scored on held-out
pairs against the true return.

oracle-700 and human-345 ask the same queries on the same schedule; on Hopper the oracle's
run hopped and its reward model ordered 0.98 of fresh pairs as the true return does, the
simulated person's 0.80–0.84 (docs/experiments/noise.md). This reads one finished run's preference
store (read-only), splits the person's labeled pairs into ``--splits`` folds, and for each
fold fits gapref's reward model (its defaults) on the other folds' pairs, six ways:

- ``person``: the person's answers as given (slips, "equal" answers, myopia);
- ``oracle``: the true order of the same pairs (what oracle-700's teacher would answer);
- ``no slips``: the person's answers with every decided one that orders its pair against
  the true return set right ("equal" answers kept);
- ``no equal``: the person's "equal" answers replaced by the true order (slips kept);
- ``flags dropped``: the person's answers without those a discriminator fitted on them
  flags at ``--flag-threshold`` (``--flagged-weight 0``);
- ``noise-aware fit``: the person's answers as given, fitted with the likelihood that
  assumes ``--label-noise`` of them random (``--reward-label-noise``, Christiano et al.).

Each fit is scored on the held-out fold's pairs of unequal true return: the share its
ensemble mean orders as the true return does. Mean ± std over folds.

    python benchmarks/label_noise.py results/grid100k/Hopper-v5/human-345/s2 [--splits 5] \\
        [--flag-threshold 0.7] [--name label_noise]
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.data.store import PreferenceStore
from gapref.preference.discriminator import Discriminator
from gapref.preference.reward_model import RewardModel, RewardModelConfig
from gapref.rundir import RunDir
from gapref.types import HUMAN_SOURCES, LabeledPairs


def labeled_with_truth(
    run_dir: Path, sources: Iterable[str] = HUMAN_SOURCES
) -> tuple[LabeledPairs, np.ndarray]:
    """The labeled pairs of ``sources`` (the person's by default) and each pair's true-return
    difference (first − second)."""
    store_path = RunDir(run_dir).prefs
    if not store_path.exists():
        raise SystemExit(f"{run_dir} has no preference store ({store_path.name}); give a run dir.")
    with PreferenceStore(store_path, readonly=True) as store:
        data = store.labeled_pairs(sources)
        query = {
            int(e["query_id"]): (int(e["seg1"]), int(e["seg2"])) for e in store.label_history()
        }  # type: ignore[call-overload]
        returns: dict[int, float] = {}
        for ids in query.values():
            for i in ids:
                if i not in returns:
                    returns[i] = store.segment(i).true_return
    diff = np.array([returns[query[int(q)][0]] - returns[query[int(q)][1]] for q in data.query_ids])
    return data, diff


def take(data: LabeledPairs, idx: np.ndarray, p: np.ndarray | None = None) -> LabeledPairs:
    """The pairs at ``idx``, with the answers ``p`` (indexed as ``data``) in place of theirs."""
    subset = data.take(idx)
    return subset if p is None else replace(subset, p=p[idx])


def variants(
    data: LabeledPairs, diff: np.ndarray, train: np.ndarray, threshold: float, seed: int
) -> dict[str, LabeledPairs]:
    """The five labelings of the pairs ``train`` (module docstring); the noise-aware fit
    uses the first."""
    truth = np.where(diff > 0, 1.0, np.where(diff < 0, 0.0, 0.5)).astype(data.p.dtype)
    decided = data.p != 0.5
    no_slips = np.where(decided & (diff != 0), truth, data.p)
    no_equal = np.where(~decided, truth, data.p)
    person = take(data, train)
    disc = Discriminator(data.obs1.shape[-1], data.act1.shape[-1], seed=seed)
    disc.fit(person, np.random.default_rng(seed))
    flagged = {qid for qid, _, _ in disc.confident_contradictions(person, threshold)}
    kept = train[~np.isin(data.query_ids[train], list(flagged))]
    return {
        "person": person,
        "oracle": take(data, train, truth),
        "no slips": take(data, train, no_slips),
        "no equal": take(data, train, no_equal),
        "flags dropped": take(data, kept),
    }


def fit(labels: LabeledPairs, seed: int, label_noise: float = 0.0) -> RewardModel:
    config = RewardModelConfig(label_noise=label_noise)
    model = RewardModel(labels.obs1.shape[-1], labels.act1.shape[-1], seed=seed, config=config)
    model.fit(labels, np.random.default_rng(seed))
    return model


def agreement(model: RewardModel, data: LabeledPairs, diff: np.ndarray) -> float:
    """Share of pairs (unequal true return) the ensemble mean orders as the true return."""
    keep = np.flatnonzero(diff != 0)
    r1 = model.segment_returns(data.obs1[keep], data.act1[keep]).mean(0)
    r2 = model.segment_returns(data.obs2[keep], data.act2[keep]).mean(0)
    return float(np.mean((r1 > r2) == (diff[keep] > 0)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", type=Path, help="a finished run directory with a simulated person")
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--flag-threshold", type=float, default=0.7)
    parser.add_argument("--label-noise", type=float, default=0.1)
    parser.add_argument("--name", default="label_noise", help="results file name")
    args = parser.parse_args()
    if args.splits < 2:
        parser.error(f"--splits {args.splits} is too few; it must be an integer >= 2")
    if not 0 <= args.label_noise < 1:
        parser.error(f"--label-noise {args.label_noise} must lie in [0, 1)")
    if not 0.5 <= args.flag_threshold <= 1:
        parser.error(f"--flag-threshold {args.flag_threshold} must lie in [0.5, 1]")
    data, diff = labeled_with_truth(args.run)
    folds = np.array_split(np.random.default_rng(0).permutation(len(data)), args.splits)
    scores: dict[str, list[float]] = {}
    sizes: dict[str, list[int]] = {}
    for k, held in enumerate(folds):
        train = np.sort(np.concatenate([f for j, f in enumerate(folds) if j != k]))
        labelings = variants(data, diff, train, args.flag_threshold, seed=k)
        models = {name: fit(labels, k) for name, labels in labelings.items()}
        models["noise-aware fit"] = fit(labelings["person"], k, args.label_noise)
        labelings["noise-aware fit"] = labelings["person"]
        for name, model in models.items():
            labels = labelings[name]
            scores.setdefault(name, []).append(agreement(model, take(data, held), diff[held]))
            sizes.setdefault(name, []).append(len(labels))
            print(f"fold {k} {name:>13}: {scores[name][-1]:.3f} ({len(labels)} pairs)")
    rows = {
        name: {
            "mean": float(np.mean(v)),
            "std": float(np.std(v)),
            "per_fold": v,
            "pairs": float(np.mean(sizes[name])),
        }
        for name, v in scores.items()
    }
    for name, row in rows.items():
        print(f"{name:>13}: {row['mean']:.3f} ± {row['std']:.3f} on held-out pairs")
    settings = {
        "splits": args.splits,
        "flag_threshold": args.flag_threshold,
        "label_noise": args.label_noise,
    }
    print(f"saved {save(args.name, {'run': str(args.run), 'settings': settings, 'rows': rows})}")


if __name__ == "__main__":
    main()
