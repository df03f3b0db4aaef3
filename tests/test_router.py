"""The labeler router: no hand-over before trust, hand-over after, audits catch a change."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from gapref.config import train_config
from gapref.data.segments import UniformSelector
from gapref.data.store import PreferenceStore
from gapref.feedback import FeedbackLoop, LabelerRouter, RouterConfig
from gapref.feedback.audit_simulation import simulate_audits
from gapref.feedback.gan import answer_diagnostics, prospective_agreement
from gapref.feedback.router import Routing
from gapref.preference.discriminator import Discriminator
from gapref.preference.reward_model import RewardModel
from gapref.rl.replay import LearnerReplayBuffer
from gapref.teachers import OracleTeacher, ScriptedTeacher
from gapref.types import Label, Segment
from toy import toy_segment

W = np.array([1.0, -1.0, 0.5], np.float32)


@dataclass
class FlippingTeacher:
    """A simulated person whose preference turns around once ``flipped`` is set."""

    noise: float = 0.0
    flipped: bool = False
    source: str = "simulated_human"

    def label(
        self, pairs: Sequence[tuple[Segment, Segment]], rng: np.random.Generator
    ) -> list[Label]:
        labels = OracleTeacher(
            eps_mistake=self.noise, seconds_per_label=5.0, source=self.source
        ).label(pairs, rng)
        if not self.flipped:
            return labels
        return [
            Label(p=None if lab.p is None else 1.0 - lab.p, source=lab.source, seconds=lab.seconds)
            for lab in labels
        ]


def toy_buffer(rng: np.random.Generator, steps: int = 3000) -> LearnerReplayBuffer:
    buf = LearnerReplayBuffer(steps, 1, 3, 1, 1)
    for t in range(steps):
        obs = rng.normal(size=(1, 3)).astype(np.float32)
        act = rng.uniform(-1, 1, (1, 1)).astype(np.float32)
        buf.add(obs, act, obs @ W, np.zeros(1, bool), obs, np.zeros((1, 1)), np.array([t]))
    # The learner's columns in one write (the trainer's fused step writes them step by step).
    buf.learner = buf.learner.replace(obs=buf.obs.copy(), act=buf.act.copy())
    return buf


def make_loop(tmp_path: Path, teacher: FlippingTeacher, **flags: object) -> FeedbackLoop:
    rng = np.random.default_rng(0)
    cfg = train_config(
        method="gan-50",
        segment_length=10,
        query_window=3000,
        learning_starts=0,
        feedback_every=1,
        reward_epochs=10,
        reward_ensemble=2,
        reward_hidden=(64, 64),
        out=tmp_path,
        **flags,
    )
    fb = cfg.feedback
    router = LabelerRouter(cfg.router, fb.labels_initial, fb.human_budget)
    store = PreferenceStore(tmp_path / "prefs.sqlite")
    return FeedbackLoop(
        config=fb,
        learning_starts=cfg.learning_starts,
        buffer=toy_buffer(rng),
        store=store,
        teacher=ScriptedTeacher(teacher, store, rng),
        selector=UniformSelector(),
        reward_model=RewardModel(3, 1, config=cfg.reward),
        rng=rng,
        discriminator=Discriminator(3, 1, lr=1e-3, label_form=cfg.discriminator.label_form),
        router=router,
        run_dir=tmp_path,
    )


def test_router_unit_rules() -> None:
    router = LabelerRouter(RouterConfig(unsure_to_human=1, audits_per_round=2), 50, 60)
    assert not router.record_fit(0.65) and router.record_fit(0.85)
    q = np.array([0.9, 0.55, 0.1, 0.48, 0.8])
    routing = router.route(q)
    assert list(routing.machine) == [0, 2, 4]
    assert list(routing.human) == [3]  # the most uncertain unsure pair goes to the person
    assert list(routing.dropped) == [1]
    assert list(routing.audits) == [0, 2]  # its two most confident answers (0.9 and 0.1)
    router.charge(57)  # 3 labels left: the audits take 2 of them before the unsure pair
    low = router.route(q)
    assert len(low.audits) == 2 and list(low.human) == [3]
    router.charge(1)
    lower = router.route(q)
    assert len(lower.audits) == 2 and len(lower.human) == 0 and list(lower.dropped) == [3, 1]
    router.charge(2)  # budget spent: nothing more for the person
    spent = router.route(np.array([0.5, 0.9]))
    assert len(spent.human) == 0 and len(spent.audits) == 0


def test_audits_where_the_discriminator_and_the_reward_model_disagree() -> None:
    router = LabelerRouter(RouterConfig(audits_per_round=3, audit_pairs="disagreement"), 0, 100)
    router.trusted = True
    q = np.array([0.99, 0.75, 0.2, 0.95, 0.05, 0.6])
    reward_first = np.array([True, False, True, True, True, False])
    # Answers 1 (0.75) and 2 (0.2) and 4 (0.05) order their pairs otherwise than the reward
    # model: all three are audited, though 0 and 3 are more confident than 1 and 2.
    assert list(router.route(q, reward_first).audits) == [1, 2, 4]
    # Two disagreements: the third audit is the most confident of the rest (0.99).
    assert list(router.route(q, reward_first | (q > 0.7)).audits) == [0, 2, 4]
    # No reward model yet (None): the most confident, as the default rule.
    assert list(router.route(q).audits) == [0, 3, 4]
    default = LabelerRouter(RouterConfig(audits_per_round=3), 0, 100)
    assert list(default.route(q, reward_first).audits) == [0, 3, 4]


def test_no_hand_over_before_trust(tmp_path: Path) -> None:
    # A person answering at random: the discriminator never earns trust.
    loop = make_loop(tmp_path, FlippingTeacher(noise=0.5), trust_accuracy=0.9)
    rounds = [loop.run_round() for _ in range(3)]
    assert not any(metrics["gan/trusted"] for metrics in rounds)
    # The person's retries are scored before the discriminator fits on them: no discriminator
    # before the first batch, then about a coin's agreement with a coin-tossing person.
    assert np.isnan(rounds[0]["gan/prospective_agreement"])
    assert rounds[0]["gan/prospective_labels"] == 0
    assert all(1 <= m["gan/prospective_labels"] <= 5 for m in rounds[1:])
    counts = loop.store.label_counts()
    assert counts["discriminator"] == 0
    # 50 first, then a retry of 5 a round (the run's rounds are not known here, so the
    # reserve of 0.4 x 100 stays whole).
    assert counts["simulated_human"] == 60


def test_hand_over_after_trust(tmp_path: Path) -> None:
    loop = make_loop(tmp_path, FlippingTeacher())
    first = loop.run_round()
    assert first["gan/trusted"] is True and first["gan/heldout_accuracy"] >= 0.8
    second = loop.run_round()
    counts = loop.store.label_counts()
    assert counts["discriminator"] > 100  # it answered most of a round of 200
    # Audits (4) and unsure pairs (at most 2) only.
    assert (
        second["gan/human_asked"]
        <= loop.router.config.audits_per_round + loop.router.config.unsure_to_human
    )
    assert first["gan/oracle_accuracy"] >= 0.8
    # Its answers, against the true return: right, and measured against a reward model only
    # once one has been fitted (after the first round).
    assert first["gan/answered_accuracy"] >= 0.8
    assert np.isnan(first["gan/reward_model_on_answered"])
    assert second["gan/answered_accuracy"] >= 0.8
    assert 0.0 <= second["gan/disagreement"] <= 1.0


def test_disagreement_audits_go_where_the_reward_model_orders_otherwise(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    loop = make_loop(tmp_path, FlippingTeacher(noise=0.2), audit_pairs="disagreement")
    router = loop.router
    assert router is not None
    routed: list[tuple[np.ndarray, np.ndarray | None, np.ndarray]] = []
    route = router.route

    def spy(q: np.ndarray, reward_first: np.ndarray | None = None) -> Routing:
        routing = route(q, reward_first)
        routed.append((q, reward_first, routing.audits))
        return routing

    monkeypatch.setattr(router, "route", spy)
    for _ in range(3):
        loop.run_round()
    assert routed[0][1] is None  # the first round routes before the reward model's first fit
    later = [r for r in routed if r[1] is not None]
    assert later, "no round routed with the reward model's order"
    audited_disagreements = 0
    for q, reward_first, audits in later:
        assert reward_first is not None and reward_first.shape == q.shape
        c = router.config.confidence
        confident = np.flatnonzero((q >= c) | (q <= 1 - c))
        differ = set(confident[(q[confident] > 0.5) != reward_first[confident]].tolist())
        chosen = set(audits.tolist())
        # Every disagreement is audited before any agreeing answer is.
        assert chosen <= differ or differ <= chosen, (chosen, differ)
        audited_disagreements += len(chosen & differ)
    assert audited_disagreements > 0  # the rule had disagreements to choose


def test_answer_diagnostics_single_out_the_answers_that_differ_from_the_reward_model() -> None:
    rng = np.random.default_rng(0)
    pairs = [(toy_segment(rng, np.ones(3)), toy_segment(rng, np.ones(3))) for _ in range(40)]
    truth = np.array([a.true_return > b.true_return for a, b in pairs])
    # The reward model orders the first 30 right and the last 10 wrong; the discriminator
    # gets the first 20 right, the next 10 wrong, and the last 10 right.
    believes = truth.copy()
    believes[30:] = ~truth[30:]
    says = truth.copy()
    says[20:30] = ~truth[20:30]

    q = np.where(says, 0.9, 0.1)
    out = answer_diagnostics(pairs, q, believes)
    assert out["gan/answered_accuracy"] == 0.75 and out["gan/reward_model_on_answered"] == 0.75
    # They differ on 20 pairs: the discriminator is right on 10 of them.
    assert out["gan/disagreement"] == 0.5 and out["gan/disagreement_accuracy"] == 0.5
    unfitted = answer_diagnostics(pairs, q, None)  # no reward model fitted yet
    assert unfitted["gan/answered_accuracy"] == 0.75 and np.isnan(unfitted["gan/disagreement"])
    assert all(np.isnan(v) for v in answer_diagnostics([], q[:0], believes[:0]).values())


def test_prospective_agreement_counts_the_decided_answers_only() -> None:
    rng = np.random.default_rng(0)
    pairs = [(toy_segment(rng, np.ones(3)), toy_segment(rng, np.ones(3))) for _ in range(5)]

    class Fixed:
        fitted = True

        def label_probability(self, asked: list) -> np.ndarray:
            where = [next(i for i, pair in enumerate(pairs) if pair is p) for p in asked]
            return np.array([0.9, 0.8, 0.9, 0.1, 0.2])[where]

    labels = [Label(p=p, source="simulated_human") for p in (1.0, 0.0, 0.5, None, 1.0)]
    # Decided: 0 (agrees), 1 and 4 (disagree); "equal" and "can't compare" carry no order.
    share, n = prospective_agreement(Fixed(), pairs, labels)  # type: ignore[arg-type]
    assert n == 3 and share == pytest.approx(1 / 3)
    assert prospective_agreement(Fixed(), pairs, [])[1] == 0  # type: ignore[arg-type]  # deferred
    Fixed.fitted = False
    unfitted = prospective_agreement(Fixed(), pairs, labels)  # type: ignore[arg-type]
    assert np.isnan(unfitted[0]) and unfitted[1] == 0


def test_audits_catch_a_change_of_mind_and_a_fine_tune_follows(tmp_path: Path) -> None:
    teacher = FlippingTeacher()
    loop = make_loop(tmp_path, teacher, audits_per_round=3, finetune_size=40, human_budget=400)
    history = [loop.run_round() for _ in range(3)]
    assert not any(m["gan/finetune"] for m in history)
    teacher.flipped = True  # the person now wants the opposite
    after = [loop.run_round() for _ in range(4)]
    tuned = [i for i, m in enumerate(after) if m["gan/finetune"]]
    assert tuned, [m["gan/audit_agreement"] for m in after]
    # Fine-tuned on the person's new answers, the discriminator follows them: its GAN-test
    # against the original oracle falls well below chance.
    assert after[tuned[0]]["gan/oracle_accuracy"] < 0.5
    # The fine-tune's batch, scored before the fit on it, shows the turn with no oracle: the
    # discriminator still orders the pairs as the person used to.
    assert after[tuned[0]]["gan/prospective_labels"] >= 30
    assert after[tuned[0]]["gan/prospective_agreement"] < 0.3


@pytest.mark.parametrize("form", ["pairwise", "literal"])
def test_discriminator_labels_are_stored_soft(tmp_path: Path, form: str) -> None:
    loop = make_loop(tmp_path, FlippingTeacher(), discriminator_label=form)
    loop.run_round()
    machine = loop.store.labeled_pairs(["discriminator"])
    assert len(machine) > 0
    assert np.all((machine.p >= 0.0) & (machine.p <= 1.0))
    assert np.all(
        np.abs(machine.p - 0.5) >= loop.router.config.confidence - 0.5 - 1e-6
    )  # confident only


def test_audits_need_clear_evidence_before_a_fine_tune() -> None:
    router = LabelerRouter(RouterConfig(), 50, 500)
    # 2 of 4 audits agree: a good discriminator audited by a person who slips can do that.
    assert not router.record_audits(np.array([1.0, 0.0, 1.0, 0.0]), np.array([0.9, 0.9, 0.1, 0.1]))
    # 0 of 4 more, all confident: clearly drifted.
    assert router.record_audits(np.array([1.0, 1.0, 0.0, 0.0]), np.array([0.1, 0.2, 0.9, 0.8]))
    router.finetuned()
    assert router.drift.statistic == 0.0  # after a fine-tune it starts afresh


def _audit_rounds(
    rounds: int, drift_at: int | None, rng: np.random.Generator, drift: str = "flip"
) -> list[bool]:
    """:func:`simulate_audits` at the defaults: 4 audits a round, confidences in [0.7, 1),
    a person with 10% mistakes."""
    assert RouterConfig().audits_per_round == 4
    return simulate_audits(RouterConfig(), rounds, rng, drift_at=drift_at, drift=drift)


def test_a_person_who_flips_preference_is_caught_within_three_rounds() -> None:
    rng = np.random.default_rng(0)
    runs = [_audit_rounds(8, drift_at=5, rng=rng) for _ in range(200)]
    caught = [any(run[5:8]) for run in runs]
    assert np.mean(caught) >= 0.95, np.mean(caught)  # 1.0 at this seed
    assert caught[0]  # the seeded run of the issue: caught in time


def test_agreement_falling_to_one_half_is_caught_within_three_rounds() -> None:
    rng = np.random.default_rng(2)
    runs = [_audit_rounds(8, drift_at=5, rng=rng, drift="half") for _ in range(200)]
    caught = np.mean([any(run[5:8]) for run in runs])
    assert caught >= 0.7, caught  # 0.835 at this seed


def test_a_good_discriminator_raises_at_most_one_false_alarm_in_twenty_rounds() -> None:
    rng = np.random.default_rng(1)
    alarms = np.array([sum(_audit_rounds(20, drift_at=None, rng=rng)) for _ in range(200)])
    assert np.mean(alarms >= 2) <= 0.06, np.mean(alarms >= 2)  # 0.035 at this seed
    assert alarms[0] <= 1


def test_the_reserve_is_never_spent_before_trust() -> None:
    router = LabelerRouter(RouterConfig(audit_reserve=0.4, finetune_size=25, retry_size=5), 50, 100)
    assert router.human_batch_size(first=True) == 50
    router.charge(50)
    assert router.human_batch_size(first=False) == 5  # a retry, at human-100's pace
    router.charge(5)
    assert router.human_batch_size(first=False) == 5
    router.charge(5)
    assert router.human_batch_size(first=False) == 0  # 100 - 60 - 40 reserved
    router.record_fit(0.9)  # trusted: the reserve pays for audits and fine-tunes
    assert router.human_batch_size(first=False) == 25
    audits = router.route(np.array([0.95, 0.72, 0.1, 0.8, 0.05, 0.99]))
    assert list(audits.audits) == [0, 2, 4, 5]  # its four most confident answers


@pytest.mark.parametrize(
    ("steps", "learning_starts", "every", "num_envs", "pretrain"),
    [
        (1000, 200, 200, 1, 0),  # a round on the last step
        (1000, 200, 300, 1, 0),
        (100_000, 5000, 10_000, 6, 0),  # the presets' schedule
        (105_000, 5000, 10_000, 1, 0),  # ... ended on a round
        (1000, 0, 100, 3, 0),  # no step 0: the first check is at n
        (1000, 100, 2, 4, 0),  # rounds closer than n fall behind
        (1000, 100, 200, 2, 300),  # PEBBLE's pre-training first
        (100, 200, 50, 1, 0),  # over before the first round
    ],
)
def test_the_rounds_a_run_holds_are_the_rounds_its_loop_runs(
    steps: int, learning_starts: int, every: int, num_envs: int, pretrain: int
) -> None:
    """The count gan's router plans its reserve by, against the loop's own ``due`` asked as
    the training loop asks it: after each step of ``num_envs`` envs, until the run's end."""
    fb = replace(train_config(env="Hopper-v5", method="human-100").feedback, feedback_every=every)
    fb = replace(fb, label_budget=10**9, pretrain_steps=pretrain)
    loop = FeedbackLoop(fb, learning_starts, *([None] * 6))  # type: ignore[arg-type]
    ran = 0
    for step in range(num_envs, math.ceil(steps / num_envs) * num_envs + 1, num_envs):
        if loop.due(step):
            loop.round_index += 1
            ran += 1
    assert fb.rounds_in(steps, learning_starts, num_envs) == ran


def test_a_discriminator_never_trusted_leaves_the_budget_to_the_person() -> None:
    # Ten rounds known: the reserve shrinks to what the rounds left could audit, so the
    # person's budget is spent on the reward model as human-100 spends it.
    router = LabelerRouter(RouterConfig(), 50, 100, rounds=10)
    asked = []
    for r in range(10):
        n = router.human_batch_size(first=r == 0, round_index=r)
        router.charge(n)
        asked.append(n)
    assert asked[0] == 50 and sum(asked) == 100, asked
    # Trusted at round 3 instead, the reserve still pays for every later round's audits.
    late = LabelerRouter(RouterConfig(), 50, 100, rounds=10)
    for r in range(3):
        late.charge(late.human_batch_size(first=r == 0, round_index=r))
    late.record_fit(0.9)
    assert late.human_left >= late.config.audits_per_round * (10 - 3)
