"""Simulated rounds of audits, from which the drift test's thresholds and rates were set
(:class:`~gapref.feedback.router.DriftDetector`): what a trusted discriminator's audits look
like with and without drift. Used by ``benchmarks/audit_rules.py`` to compare audit rules and
by the tests of the drift test; no run calls it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from gapref.feedback.router import LabelerRouter, RouterConfig

AuditRule = Callable[[np.ndarray, int, np.random.Generator], np.ndarray]
"""Picks ``k`` audits among a round's answers ``q`` (indices), for :func:`simulate_audits`."""


def simulate_audits(
    config: RouterConfig,
    rounds: int,
    rng: np.random.Generator,
    drift_at: int | None = None,
    drift: str = "flip",
    low: float = 0.7,
    mistakes: float = 0.1,
    rule: AuditRule | None = None,
) -> list[bool]:
    """Rounds of a trusted, calibrated discriminator audited under ``config``; True where the
    drift test fired (the rates in :class:`DriftDetector` come from here).

    Each round it answers 50 pairs with confidence c uniform in [``low``, 1) and is right
    with probability c; the person answers the truth and slips with ``mistakes``. From round
    ``drift_at`` on, ``drift="flip"``: the person prefers the opposite; ``"half"``: the
    discriminator is right only half the time, at any confidence. ``rule`` picks the audits
    instead of the router's own rule (to compare rules: ``benchmarks/audit_rules.py``).
    """
    router = LabelerRouter(config, 0, 10**9)
    router.trusted = True
    fired = []
    for r in range(rounds):
        c = rng.uniform(low, 1.0, size=50)
        says_first = rng.random(50) < 0.5
        q = np.where(says_first, c, 1.0 - c)
        drifted = drift_at is not None and r >= drift_at
        right = rng.random(50) < (0.5 if drifted and drift == "half" else c)
        truth_first = np.where(right, says_first, ~says_first)
        if drifted and drift == "flip":
            truth_first = ~truth_first
        person_first = np.where(rng.random(50) < mistakes, ~truth_first, truth_first)
        k = config.audits_per_round
        audits = router.route(q).audits if rule is None else rule(q, k, rng)
        fired.append(router.record_audits(person_first[audits].astype(float), q[audits]))
        if fired[-1]:
            router.finetuned()
    return fired
