"""Which audits catch drift: the router's rule (its most confident answers) against the rule
before it (half where it is least sure, half at random), at several drift thresholds.

A trusted, calibrated discriminator answers 50 pairs a round with confidence c uniform in
[--low, 1); the person answers the truth and slips with probability 0.1; the drift test is
gapref's own (:func:`~gapref.feedback.audit_simulation.simulate_audits`). For each rule and
threshold, over --runs seeded runs: how often a person who flips preference, and a fall of
agreement to 1/2 at every confidence, is caught within 3 rounds, and how often 20 rounds
without drift raise 2 or more false alarms (the three targets).

    python benchmarks/audit_rules.py [--runs 400] [--audits 4] [--low 0.7]
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.feedback.audit_simulation import AuditRule, simulate_audits
from gapref.feedback.router import RouterConfig


def least_sure_and_random(q: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """The rule before: half where it is least sure, the rest at random among its answers."""
    by_doubt = np.argsort(np.abs(q - 0.5), kind="stable")
    half = by_doubt[: (k + 1) // 2]
    rest = rng.choice(by_doubt[len(half) :], size=k - len(half), replace=False)
    return np.concatenate([half, rest])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=400)
    parser.add_argument("--audits", type=int, default=4, help="audits a round")
    parser.add_argument("--low", type=float, default=0.7, help="lowest confidence answered")
    args = parser.parse_args()
    rules: dict[str, AuditRule | None] = {
        "most_confident": None,  # the router's own
        "least_sure_and_random": least_sure_and_random,
    }
    rows = []
    for name, rule in rules.items():
        for threshold in (3.0, 4.0, 5.0):
            rng = np.random.default_rng(0)
            figures = {}
            config = RouterConfig(audits_per_round=args.audits, drift_threshold=threshold)
            for drift in ("flip", "half"):
                caught = [
                    any(simulate_audits(config, 8, rng, 5, drift, args.low, rule=rule)[5:])
                    for _ in range(args.runs)
                ]
                figures[f"{drift}_caught_within_3"] = float(np.mean(caught))
            alarms = [
                sum(simulate_audits(config, 20, rng, None, low=args.low, rule=rule))
                for _ in range(args.runs)
            ]
            figures["two_false_alarms_in_20"] = float(np.mean(np.array(alarms) >= 2))
            rows.append({"rule": name, "threshold": threshold, **figures})
            print(
                f"{name:22s} threshold {threshold:.0f}: flip {figures['flip_caught_within_3']:.2f}"
                f"  half {figures['half_caught_within_3']:.2f}"
                f"  >=2 false alarms in 20 rounds {figures['two_false_alarms_in_20']:.3f}"
            )
    path = save("audit_rules", {"settings": vars(args), "rows": rows})
    print(f"saved {path}")


if __name__ == "__main__":
    main()
