"""Can the person's labels after the first batch keep the discriminator right as the policy
moves? A replay on a finished run's segments, no RL.

A GAN-assisted run stores every segment it showed anyone, round by round: the states the
policy visited as it learned. This replays the discriminator's side of a run on them, with
the simulated person (10% mistakes) answering: 50 labels on pairs of round 0's segments, then
one of these schedules for the other 50 of gan-50's budget, and before each later round's
labels, its GAN-test on 200 fresh pairs of that round's segments (its accuracy against the
true return), the share it is sure of (q >= 0.7 or <= 0.3) and how right those answers are:

- ``none``: the first fit answers every round (a run whose drift test never fires);
- ``audits``: each round the person labels its 4 most confident pairs (gan-50's audits) and
  the discriminator is refitted on every person label;
- ``fresh``: every 2 rounds the person labels 10 fresh pairs of the round, refitted likewise
  (the paper's periodic fine-tune, Algorithm 1's PATHBACK(T)).

``--ceiling`` also fits a discriminator on 100 labels of a round's own segments and scores it
on the round's other segments: how well these pairs can be ordered at all.

    python benchmarks/discriminator_refresh.py results/grid100k/Hopper-v5/gan-50/s0 [...] \
        [--seeds 3] [--ceiling 4,7] [--name grid100k/discriminator_refresh_Hopper-v5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.data.store import PreferenceStore
from gapref.preference.discriminator import Discriminator
from gapref.rundir import RunDir
from gapref.teachers.oracle import SimulatedHuman
from gapref.types import Label, LabeledPairs, Segment, oracle_agreement

Pair = tuple[Segment, Segment]
SCHEDULES = {"none": ("none", 0, 1), "audits": ("audits", 4, 1), "fresh": ("fresh", 10, 2)}
FIRST, BUDGET, TEST_PAIRS, CONFIDENCE = 50, 100, 200, 0.7


def segments_by_round(run_dir: Path) -> dict[int, list[Segment]]:
    """Every segment the run stored, by the round of the first query that showed it."""
    with PreferenceStore(RunDir(run_dir).prefs, readonly=True) as store:
        by_round: dict[int, list[Segment]] = {}
        seen: set[int] = set()
        for entry in store.label_history():
            for key in ("seg1", "seg2"):
                segment_id = int(entry[key])  # type: ignore[call-overload]
                if segment_id not in seen:
                    seen.add(segment_id)
                    round_index = int(entry["round"])  # type: ignore[call-overload]
                    by_round.setdefault(round_index, []).append(store.segment(segment_id))
    return by_round


def random_pairs(segments: list[Segment], n: int, rng: np.random.Generator) -> list[Pair]:
    picks = [rng.choice(len(segments), 2, replace=False) for _ in range(n)]
    return [(segments[i], segments[j]) for i, j in picks]


def labeled(pairs: list[Pair], labels: list[Label]) -> LabeledPairs:
    keep = [k for k, label in enumerate(labels) if label.p is not None]
    kept = [pairs[k] for k in keep]
    return LabeledPairs(
        obs1=np.stack([a.obs for a, _ in kept]),
        act1=np.stack([a.act for a, _ in kept]),
        obs2=np.stack([b.obs for _, b in kept]),
        act2=np.stack([b.act for _, b in kept]),
        p=np.array([labels[k].p for k in keep], np.float32),
        sources=np.array(["simulated_human"] * len(kept)),
        query_ids=np.arange(len(kept)),
    )


def scores(disc: Discriminator, pairs: list[Pair]) -> tuple[np.ndarray, dict[str, float]]:
    q = disc.label_probability(pairs)
    sure = np.abs(q - 0.5) >= CONFIDENCE - 0.5
    answered = [p for p, s in zip(pairs, sure, strict=True) if s]
    return q, {
        "gan_test": oracle_agreement(pairs, q > 0.5),
        "coverage": float(sure.mean()),
        "answered_right": oracle_agreement(answered, q[sure] > 0.5) if answered else float("nan"),
    }


def replay(by_round: dict[int, list[Segment]], schedule: str, seed: int) -> list[dict]:
    kind, size, every = SCHEDULES[schedule]
    rng = np.random.default_rng(seed)
    person = SimulatedHuman()
    first = by_round[0][0]
    disc = Discriminator(first.obs.shape[1], first.act.shape[1], seed=seed)
    pairs = random_pairs(by_round[0], FIRST, rng)
    labels = person.label(pairs, rng)
    disc.fit(labeled(pairs, labels), rng)
    rows = []
    for round_index in sorted(by_round)[1:]:
        test = random_pairs(by_round[round_index], TEST_PAIRS, rng)
        q, row = scores(disc, test)
        rows.append({"round": round_index, **row})
        if kind == "none" or round_index % every or len(pairs) >= BUDGET:
            continue
        n = min(size, BUDGET - len(pairs))
        if kind == "audits":
            new = [test[i] for i in np.argsort(-np.abs(q - 0.5), kind="stable")[:n]]
        else:
            new = random_pairs(by_round[round_index], n, rng)
        pairs, labels = pairs + new, labels + person.label(new, rng)
        disc.fit(labeled(pairs, labels), rng)
    return rows


def ceiling(by_round: dict[int, list[Segment]], round_index: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    segments = list(by_round[round_index])
    rng.shuffle(segments)  # type: ignore[arg-type]
    half = len(segments) // 2
    train, test = random_pairs(segments[:half], 100, rng), random_pairs(segments[half:], 200, rng)
    disc = Discriminator(segments[0].obs.shape[1], segments[0].act.shape[1], seed=seed)
    disc.fit(labeled(train, SimulatedHuman().label(train, rng)), rng)
    return oracle_agreement(test, disc.label_probability(test) > 0.5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="GAN-assisted run directories")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--ceiling", default="", help="rounds to fit on their own segments")
    parser.add_argument("--name", default="discriminator_refresh", help="results file name")
    args = parser.parse_args()
    results: dict[str, dict] = {}
    for run in args.runs:
        by_round = segments_by_round(run)
        print(f"{run}: segments by round {[len(by_round[r]) for r in sorted(by_round)]}")
        out: dict[str, object] = {}
        for schedule in SCHEDULES:
            start = time.perf_counter()
            runs = [replay(by_round, schedule, seed) for seed in range(args.seeds)]
            tests = np.array([[row["gan_test"] for row in rows] for rows in runs])
            right = np.nanmean([[row["answered_right"] for row in rows] for rows in runs])
            cover = np.mean([[row["coverage"] for row in rows] for rows in runs])
            out[schedule] = runs
            print(
                f"  {schedule:7s} GAN-test by round (mean of {args.seeds} seeds) "
                f"{np.round(tests.mean(0), 2).tolist()}; rounds under 0.7 per seed "
                f"{(tests < 0.7).sum(1).tolist()}; sure of {cover:.2f}, right there {right:.2f}"
                f" ({time.perf_counter() - start:.0f} s)",
                flush=True,
            )
        for r in [int(x) for x in args.ceiling.split(",") if x]:
            values = [ceiling(by_round, r, seed) for seed in range(args.seeds)]
            out[f"ceiling_round_{r}"] = values
            print(f"  round {r}, 100 labels of its own segments: GAN-test {np.mean(values):.2f}")
        results[str(run)] = out
    settings = vars(args) | {"runs": [str(r) for r in args.runs]}
    print(f"saved {save(args.name, {'settings': settings, 'results': results})}")


if __name__ == "__main__":
    main()
