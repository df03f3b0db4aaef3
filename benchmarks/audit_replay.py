"""Which audits would have caught a real run's drift: the router's rule replayed on the
discriminator's stored answers beside other rules.

``audit_rules.py`` compares audit rules on a simulated discriminator whose drift strikes
every confidence alike. In the Hopper runs it did not: the discriminator's most confident
answers stayed mostly right while the rest fell to ~0.66, on states the person's labels did
not cover (docs/experiments/discriminator.md). This replays each round of finished
GAN-assisted runs from their preference stores (read-only): the discriminator's answers with
their confidence, and the true return of both segments. Each rule picks ``--audits`` of a
round's answers, a simulated person answers them from the true return with ``--mistakes``
slips, and gapref's own drift test (:class:`~gapref.feedback.router.DriftDetector`, at
``--threshold``) is fed the audits, over ``--draws`` seeded draws of the person's slips (and
of the random rule).

Rules: ``most_confident`` (the router's), ``least_sure``, ``random``, and ``novel``: the
answers whose segments lie farthest from every state the person had labeled before that
round (the mean over a segment's steps of the nearest such state's distance, each
observation dimension scaled by its spread over those states).

Per rule: how right the audited answers were against all of the round's answers (an audit
that looks where the discriminator is right sees no drift), how often a round whose answers
were right less than 0.7 of the time was followed by an alarm in it or the 3 rounds after,
and the alarms per round in rounds whose answers were right at least 0.8 of the time. The
real runs' fine-tunes stay in the replay: after the run's own alarms its answers changed, so
this says which rule sees the drift that happened, not what a run would do under it.

    python benchmarks/audit_replay.py results/grid100k-pretrain/Hopper-v5/gan-50/s{0,1,2} \\
        [--audits 4] [--draws 400] [--name audit_replay]
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.data.store import PreferenceStore
from gapref.experiments.targets import FINETUNE_WITHIN, GAN_TEST_FLOOR
from gapref.feedback.router import DriftDetector, RouterConfig
from gapref.rundir import RunDir
from gapref.types import HUMAN_SOURCES

HEALTHY = 0.8
"""Rounds whose answers were right at least this often count for false alarms."""

Rule = Callable[[np.ndarray, np.ndarray, int, np.random.Generator], np.ndarray]
"""(confidences [N], novelty [N], k, rng) -> the indices of k audits."""

RULES: dict[str, Rule] = {
    "most_confident": lambda c, nov, k, rng: np.argsort(-c, kind="stable")[:k],
    "least_sure": lambda c, nov, k, rng: np.argsort(c, kind="stable")[:k],
    "random": lambda c, nov, k, rng: rng.choice(len(c), size=min(k, len(c)), replace=False),
    "novel": lambda c, nov, k, rng: np.argsort(-nov, kind="stable")[:k],
}


def nearest_distance(states: np.ndarray, reference: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """For each row of ``states`` ``[N, D]``, the distance to its nearest row of
    ``reference`` ``[M, D]``."""
    out = np.empty(len(states))
    ref_sq = (reference**2).sum(1)
    for start in range(0, len(states), chunk):
        block = states[start : start + chunk]
        d2 = (block**2).sum(1)[:, None] - 2.0 * block @ reference.T + ref_sq[None, :]
        out[start : start + chunk] = np.sqrt(np.maximum(d2.min(1), 0.0))
    return out


def run_rounds(run_dir: Path) -> list[dict[str, np.ndarray]]:
    """Per round with discriminator answers: each answer's confidence, whether it ordered
    the pair as the true return does (pairs of equal return left out) and its novelty."""
    store_path = RunDir(run_dir).prefs
    if not store_path.exists():
        raise SystemExit(f"{run_dir} has no preference store ({store_path.name}); give a run dir.")
    with PreferenceStore(store_path, readonly=True) as store:
        history = [e for e in store.label_history() if e["active"] and e["p"] is not None]
        segments: dict[int, tuple[np.ndarray, float]] = {}

        def segment(segment_id: int) -> tuple[np.ndarray, float]:
            if segment_id not in segments:
                seg = store.segment(segment_id)
                segments[segment_id] = (np.asarray(seg.obs, dtype=np.float64), seg.true_return)
            return segments[segment_id]

        rounds = sorted({int(e["round"]) for e in history})  # type: ignore[call-overload]
        out = []
        for r in rounds:
            person_before = [
                e
                for e in history
                if e["source"] in HUMAN_SOURCES and int(e["round"]) < r  # type: ignore[call-overload]
            ]
            answers = [
                e
                for e in history
                if e["source"] == "discriminator" and int(e["round"]) == r  # type: ignore[call-overload]
            ]
            if not answers or not person_before:
                continue
            seen_ids = {int(e[k]) for e in person_before for k in ("seg1", "seg2")}  # type: ignore[call-overload]
            seen = np.concatenate([segment(i)[0] for i in sorted(seen_ids)])
            scale = seen.std(0) + 1e-6
            seen = seen / scale
            conf, right, novelty = [], [], []
            for e in answers:
                (obs1, ret1), (obs2, ret2) = segment(int(e["seg1"])), segment(int(e["seg2"]))  # type: ignore[call-overload]
                if ret1 == ret2:
                    continue
                q = float(e["p"])  # type: ignore[arg-type]
                conf.append(max(q, 1.0 - q))
                right.append((q > 0.5) == (ret1 > ret2))
                both = np.concatenate([obs1, obs2]) / scale
                novelty.append(float(nearest_distance(both, seen).mean()))
            if conf:
                out.append(
                    {
                        "round": np.array(r),
                        "confidence": np.array(conf),
                        "right": np.array(right),
                        "novelty": np.array(novelty),
                    }
                )
    return out


def replay(
    rounds: list[dict[str, np.ndarray]],
    rule: Rule,
    audits: int,
    draws: int,
    threshold: float,
    mistakes: float,
    seed: int = 0,
) -> dict[str, float]:
    """The rule's audits over ``draws`` draws of the person's slips (module docstring)."""
    rng = np.random.default_rng(seed)
    accuracy = np.array([r["right"].mean() for r in rounds])
    drops = np.flatnonzero(accuracy < GAN_TEST_FLOOR)
    healthy = accuracy >= HEALTHY
    audited_right, caught, false_alarms = [], [], []
    for _ in range(draws):
        detector = DriftDetector(threshold, mistakes)
        fired = np.zeros(len(rounds), dtype=bool)
        for i, r in enumerate(rounds):
            picked = rule(r["confidence"], r["novelty"], audits, rng)
            for j in picked:
                person_right = rng.random() >= mistakes
                agree = bool(r["right"][j]) == person_right  # both right, or both wrong
                fired[i] |= detector.update(agree, float(r["confidence"][j]))
            audited_right.extend(r["right"][picked])
        for d in drops:
            if d + FINETUNE_WITHIN < len(rounds):  # a drop with rounds left to catch it in
                caught.append(fired[d : d + FINETUNE_WITHIN + 1].any())
        if healthy.any():
            false_alarms.append(fired[healthy].mean())
    return {
        "audited_right": float(np.mean(audited_right)),
        "drops": int(sum(d + FINETUNE_WITHIN < len(rounds) for d in drops)),
        "caught_within_3": float(np.mean(caught)) if caught else float("nan"),
        "healthy_rounds": int(healthy.sum()),
        "alarms_per_healthy_round": float(np.mean(false_alarms)) if false_alarms else float("nan"),
    }


def main() -> None:
    defaults = RouterConfig()
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="GAN-assisted run directories")
    parser.add_argument("--audits", type=int, default=defaults.audits_per_round)
    parser.add_argument("--draws", type=int, default=400)
    parser.add_argument("--threshold", type=float, default=defaults.drift_threshold)
    parser.add_argument("--mistakes", type=float, default=defaults.person_mistake_rate)
    parser.add_argument("--name", default="audit_replay", help="results file name")
    args = parser.parse_args()
    if args.audits <= 0 or args.draws <= 0:
        parser.error(f"--audits {args.audits} and --draws {args.draws} must be positive integers")
    out: dict[str, object] = {
        "settings": {k: v for k, v in vars(args).items() if k not in ("runs", "name")}
    }
    for run in args.runs:
        rounds = run_rounds(run)
        if not rounds:
            print(f"{run}: no round with discriminator answers; skipped")
            continue
        accuracy = [round(float(r["right"].mean()), 3) for r in rounds]
        per_rule = {
            name: replay(rounds, rule, args.audits, args.draws, args.threshold, args.mistakes)
            for name, rule in RULES.items()
        }
        # How novelty and being right go together: does the drift sit on new states?
        nov = np.concatenate([r["novelty"] for r in rounds])
        right = np.concatenate([r["right"] for r in rounds])
        halves = nov > np.median(nov)
        out[str(run)] = {
            "answers_right_by_round": accuracy,
            "answers_per_round": [len(r["right"]) for r in rounds],
            "right_on_newer_half": float(right[halves].mean()),
            "right_on_older_half": float(right[~halves].mean()),
            "rules": per_rule,
        }
        print(f"{run}: answers right by round {accuracy}")
        print(
            f"  right on the newer half of states {right[halves].mean():.2f}, "
            f"the older half {right[~halves].mean():.2f}"
        )
        for name, row in per_rule.items():
            print(
                f"  {name:>14}: audited right {row['audited_right']:.2f}, drops caught within "
                f"3 rounds {row['caught_within_3']:.2f} (of {row['drops']}), alarms per "
                f"healthy round {row['alarms_per_healthy_round']:.3f} (of {row['healthy_rounds']})"
            )
    print(f"saved {save(args.name, out)}")


if __name__ == "__main__":
    main()
