"""The named presets, as data: envs (their task sentence), methods (the paper's Table 1 rows
and the baselines beside them), network sizes and learners. A preset is chosen by name on the
command line; ``gapref.config`` resolves it into a run's settings."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class EnvPreset:
    """What gapref knows about an env beyond its Gymnasium id."""

    task: str
    """The behaviour in words, shown to a person who labels (the paper's C1 criterion)."""


#: The paper's four robots and Walker2d. Any other Gymnasium MuJoCo id works as well.
ENV_PRESETS: dict[str, EnvPreset] = {
    "Swimmer-v5": EnvPreset(task="swim forward (to the right) as fast as possible"),
    "Hopper-v5": EnvPreset(task="hop forward (to the right) fast without falling"),
    "HalfCheetah-v5": EnvPreset(task="run forward (to the right) as fast as possible"),
    "Ant-v5": EnvPreset(task="walk forward (along +x) fast without flipping over"),
    "Walker2d-v5": EnvPreset(task="walk forward (to the right) fast without falling"),
}


@dataclass(frozen=True)
class MethodPreset:
    """A row of the paper's Table 1 as data: who labels, how many, how often.

    ``teacher is None`` means the learner trains on the true reward (no preferences at all).
    The paper schedules rounds "every 100 episodes" or "per episode"; episodes of a learning
    hopper grow from ~20 to 1000 steps, so rounds are placed every ``every`` env steps instead.
    """

    teacher: str | None
    initial: int = 0
    per_round: int = 0
    every: int = 10_000
    budget: int = 0
    query_selection: str = "uniform"
    ensemble_size: int = 3
    discriminator: bool = False
    """GAN-assisted: ``initial`` labels come from the person to train the discriminator, which
    then gives ``per_round`` labels a round; ``human_budget`` caps the person's labels."""
    human_budget: int = 0
    actor_objective: str = "sac"
    pretrain_steps: int = 0
    """PEBBLE: env steps after the random warm-up spent maximising the k-NN state entropy
    before the first label is asked (the critics are then reset)."""
    crop_min: float = 1.0
    """SURF: shortest temporal crop of a labeled pair, as a share of the segment (1: none)."""
    pseudo_threshold: float | None = None
    """SURF: a reward-model member pseudo-labels an unlabeled pair at this confidence."""


_PERSON_100 = MethodPreset(teacher="simulated_human", initial=50, per_round=5, budget=100)
"""gan-50's person budget on gan-50's schedule: human-100, pebble and surf compare at it."""


_PEBBLE = dataclasses.replace(_PERSON_100, query_selection="disagreement", pretrain_steps=5_000)


METHODS: dict[str, MethodPreset] = {
    # SAC on the environment's reward: the upper reference line.
    "real-reward": MethodPreset(teacher=None),
    # A synthetic oracle: 175 labels first, then 175 per round (paper: per 100 episodes).
    "synthetic-175": MethodPreset(
        teacher="oracle", initial=175, per_round=175, every=20_000, budget=1750
    ),
    # A (simulated) person: 175 or 345 labels first, then 6 online clips per round; the
    # budget keeps the bill under the paper's "less than 1 hour" at 5 s a label.
    "human-175": MethodPreset(
        teacher="simulated_human", initial=175, per_round=6, every=1_000, budget=700
    ),
    "human-345": MethodPreset(
        teacher="simulated_human", initial=345, per_round=6, every=1_000, budget=700
    ),
    # Christiano et al. 2017: reward ensemble, queries chosen by its disagreement, 700 labels.
    "christiano": MethodPreset(
        teacher="simulated_human",
        initial=100,
        per_round=50,
        every=10_000,
        budget=700,
        query_selection="disagreement",
    ),
    # An ablation of gan-50: the same person's budget of 100 labels (50 first, then 5 every
    # 10k steps, as gan-50's audits and fine-tunes come) and the same actor objective, but no
    # discriminator answering in the person's place. What the discriminator adds is gan-50
    # against this row.
    "human-100": dataclasses.replace(_PERSON_100, actor_objective="preference"),
    # PEBBLE (Lee et al. 2021): unsupervised pre-training on the k-NN state entropy, then
    # queries chosen by the ensemble's disagreement, the buffer relabelled after every fit.
    # The person's budget and schedule are human-100's, so the three rows compare at 100.
    "pebble": _PEBBLE,
    # SURF (Park et al. 2022), on PEBBLE as in its paper: each reward-model member also fits
    # unlabeled pairs it is >= 99% sure of, and labeled pairs are compared on temporal crops
    # of 90-100% of the segment.
    "surf": dataclasses.replace(_PEBBLE, crop_min=0.9, pseudo_threshold=0.99),
    # The paper's GAN-assisted methods: the person labels 50 (175) pairs to train the
    # discriminator, which then labels 50 (175) pairs a round; sparse audits and fine-tunes
    # after that, within a human budget of 100 (250) labels.
    "gan-50": MethodPreset(
        teacher="simulated_human",
        initial=50,
        per_round=50,
        every=10_000,
        budget=10_000,
        discriminator=True,
        human_budget=100,
        actor_objective="preference",
    ),
    "gan-175": MethodPreset(
        teacher="simulated_human",
        initial=175,
        per_round=175,
        every=10_000,
        budget=10_000,
        discriminator=True,
        human_budget=250,
        actor_objective="preference",
    ),
}


@dataclass(frozen=True)
class NetSizes:
    """Hidden layer sizes of every network of a run."""

    actor: tuple[int, ...]
    critic: tuple[int, ...]
    reward: tuple[int, ...]
    discriminator: tuple[int, ...]


NETS: dict[str, NetSizes] = {
    # The usual SAC (CleanRL, SB3, Tianshou, SBX) and PEBBLE/SURF-sized reward models: what
    # learns best per env step (docs/results.md has the measurement). The discriminator keeps
    # the paper's size: it is trained on 50-250 labels only.
    "default": NetSizes(
        actor=(256, 256), critic=(256, 256), reward=(256, 256), discriminator=(64, 64)
    ),
    # The paper as written: actor 2 x 64, critics 1 x 64, reward model and discriminator 2 x 64.
    "paper": NetSizes(actor=(64, 64), critic=(64,), reward=(64, 64), discriminator=(64, 64)),
}


@dataclass(frozen=True)
class Learner:
    """An actor-critic: the SAC settings it brings (``learn.sac.SACConfig`` fields)."""

    lr: float
    crossq: bool = False
    policy_delay: int = 1
    adam_b1: float = 0.9


LEARNERS: dict[str, Learner] = {
    # Twin critics with Polyak-averaged targets (Haarnoja et al. 2018), SB3's and CleanRL's rate.
    "sac": Learner(lr=3e-4),
    # Batch-renormalised critics without targets (Bhatt et al. 2024), SBX's CrossQ settings.
    "crossq": Learner(lr=1e-3, crossq=True, policy_delay=3, adam_b1=0.5),
}


QUERY_SELECTIONS = ("uniform", "disagreement", "entropy")


ACTOR_OBJECTIVES = ("sac", "preference")


DISCRIMINATOR_LABELS = ("pairwise", "literal")
