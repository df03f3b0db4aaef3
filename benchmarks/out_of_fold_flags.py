"""Does a label's out-of-fold verdict find the person's wrong labels better than the fit that
trained on it? Precision and recall of flagging, against the true return, on finished runs.

RIME (``--reward-denoise rime``) judges each label by the ensemble fitted on the labels before,
that label among them: a wrong label the network has fitted looks right to it. Here each
finished run's person labels (read-only from its store) are judged two ways by gapref's reward
model (its defaults, no denoising):

- ``in-sample``: one fit on every label, each label judged by it (RIME's view);
- ``out-of-fold``: ``--splits`` folds, each label judged by the fit on the other folds, which
  never saw it;
- ``out-of-fold, twice``: the same folds fitted again without the labels the first pass gave
  under ``--first-pass`` (each label still judged by fits that never saw it): a judge that
  learns less from the wrong labels it has found;
- ``clean out-of-fold``: the same folds, each fit on the other folds' true order (what the
  oracle would have answered): what a judge with no wrong labels to learn from could catch,
  the ceiling of any selection by the reward model.

A label is flagged where the judge gives the answer the person gave a probability under each
``--below``; flags are scored as the run's own report scores RIME's ("equal" answers and true
ties are neither right nor wrong). The bar of the noisy-person work: >= 50% of the wrong labels
caught at >= 80% precision.

    cd benchmarks && python out_of_fold_flags.py \\
        ../results/robust100k-reward-denoise-rime-250/*/human-100/s* \\
        [--splits 5] [--below 0.5 0.3 0.2 0.1] [--first-pass 0.3] [--name out_of_fold_flags]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]
from label_noise import labeled_with_truth, take  # type: ignore[import-not-found]

from gapref.preference.denoise import score_selection
from gapref.preference.reward_model import RewardModel
from gapref.types import LabeledPairs


def answer_probability(model: RewardModel, data: LabeledPairs) -> np.ndarray:
    """The ensemble mean's probability of the answer each label gave ``[N]`` (0.5 for
    "equal")."""
    r1 = model.segment_returns(data.obs1, data.act1)
    r2 = model.segment_returns(data.obs2, data.act2)
    first = np.asarray(1.0 / (1.0 + np.exp(-(r1 - r2)))).mean(0)
    p = np.asarray(data.p)
    return np.where(p == 0.5, 0.5, np.where(p > 0.5, first, 1.0 - first))


def fitted(data: LabeledPairs, seed: int) -> RewardModel:
    model = RewardModel(data.obs1.shape[-1], data.act1.shape[-1], seed=seed)
    model.fit(data, np.random.default_rng(seed))
    return model


def verdicts(
    data: LabeledPairs, diff: np.ndarray, splits: int, first_pass: float
) -> dict[str, np.ndarray]:
    """Each label's answer probability under a fit that saw it, one that did not (once, then
    again without the first pass's flags), and one that did not and learned from the true
    order (true-return differences ``diff`` ``[N]``)."""
    truth = np.where(diff > 0, 1.0, np.where(diff < 0, 0.0, 0.5)).astype(data.p.dtype)
    in_sample = answer_probability(fitted(data, 0), data)
    out, twice, clean = np.empty(len(data)), np.empty(len(data)), np.empty(len(data))
    folds = np.array_split(np.random.default_rng(0).permutation(len(data)), splits)
    rests = [
        np.sort(np.concatenate([f for j, f in enumerate(folds) if j != k])) for k in range(splits)
    ]
    for k, (held, rest) in enumerate(zip(folds, rests, strict=True)):
        out[held] = answer_probability(fitted(take(data, rest), k + 1), take(data, held))
        oracle = fitted(take(data, rest, truth), k + 1)
        clean[held] = answer_probability(oracle, take(data, held))
    kept = out >= first_pass
    for k, (held, rest) in enumerate(zip(folds, rests, strict=True)):
        twice[held] = answer_probability(
            fitted(take(data, rest[kept[rest]]), k + 1), take(data, held)
        )
    return {
        "in-sample": in_sample,
        "out-of-fold": out,
        "out-of-fold, twice": twice,
        "clean out-of-fold": clean,
    }


def gaps(p: np.ndarray, diff: np.ndarray) -> dict[str, float]:
    """The median |true return difference| of the pairs the person answered wrong and of
    those answered right (decided answers, pairs of unequal return)."""
    decided = (p != 0.5) & (diff != 0)
    wrong = decided & ((p > 0.5) != (diff > 0))
    return {
        "wrong": float(np.median(np.abs(diff[wrong]))) if wrong.any() else float("nan"),
        "right": float(np.median(np.abs(diff[decided & ~wrong]))),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", type=Path, nargs="+", help="finished runs of a simulated person")
    parser.add_argument("--splits", type=int, default=5)
    parser.add_argument("--below", type=float, nargs="+", default=[0.5, 0.3, 0.2, 0.1])
    parser.add_argument(
        "--first-pass", type=float, default=0.3, help="flags the second pass fits without"
    )
    parser.add_argument("--name", default="out_of_fold_flags", help="results file name")
    args = parser.parse_args()
    if args.splits < 2:
        parser.error(f"--splits {args.splits} is too few; it must be an integer >= 2")
    if not all(0 < b <= 0.5 for b in args.below):
        parser.error(f"--below {args.below}: each must lie in (0, 0.5]")
    runs = []
    for run in args.runs:
        data, diff = labeled_with_truth(run)
        person = np.ones(len(data), bool)
        judged = verdicts(data, diff, args.splits, args.first_pass)
        gap = gaps(np.asarray(data.p), diff)
        row: dict[str, object] = {"run": str(run), "labels": len(data), "median_gap": gap}
        print(
            f"{run}: median |return difference| {gap['wrong']:.1f} wrong, {gap['right']:.1f} right"
        )
        for judge, prob in judged.items():
            for below in args.below:
                score = score_selection(np.asarray(data.p), diff, prob < below, person)
                row[f"{judge} < {below}"] = {
                    "wrong": score.wrong,
                    "caught": score.caught,
                    "thrown": score.thrown,
                }
                print(
                    f"{run}: {judge} < {below}: caught {score.caught} of {score.wrong} wrong,"
                    f" threw {score.thrown} right (precision {score.precision:.2f},"
                    f" recall {score.recall:.2f})",
                    flush=True,
                )
        runs.append(row)
    totals = summarise(runs)
    for key, t in totals.items():
        print(
            f"all runs, {key}: precision {t['precision']:.2f}, recall {t['recall']:.2f}"
            f" ({t['caught']} of {t['wrong']}); the bar met on {t['bar_met']} of {len(runs)} runs"
        )
    settings = {"splits": args.splits, "below": args.below, "first_pass": args.first_pass}
    print(f"saved {save(args.name, {'settings': settings, 'runs': runs, 'totals': totals})}")


def summarise(runs: list[dict[str, object]]) -> dict[str, dict[str, float]]:
    """Per judge and bar: the runs' counts summed, the pooled precision and recall, and on
    how many runs the bar (>= 50% caught at >= 80% precision) was met."""
    totals: dict[str, dict[str, float]] = {}
    for row in runs:
        for key, value in row.items():
            if isinstance(value, dict):
                total = totals.setdefault(key, {"wrong": 0, "caught": 0, "thrown": 0, "bar_met": 0})
                for k in ("wrong", "caught", "thrown"):
                    total[k] += value[k]
                judged = value["caught"] + value["thrown"]
                met = judged and value["caught"] >= 0.8 * judged
                total["bar_met"] += int(bool(met) and value["caught"] >= 0.5 * value["wrong"])
    for t in totals.values():
        t["precision"] = t["caught"] / max(t["caught"] + t["thrown"], 1)
        t["recall"] = t["caught"] / max(t["wrong"], 1)
    return totals


if __name__ == "__main__":
    main()
