"""Configuration: one frozen dataclass per command, and the named presets as data.

The docstring under each field is its ``--help`` line (read by tyro). Values that follow from
a config (the label schedule a method implies, a run's directory) are computed by functions
here, never by mutating a config.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import gymnasium as gym
import tyro

from gapref.rundir import RunDir
from gapref.teachers import TEACHERS


class ConfigError(ValueError):
    """A value a user gave is not accepted; the message is one sentence saying which and why."""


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

TEACHER_NAMES = tuple(TEACHERS)
QUERY_SELECTIONS = ("uniform", "disagreement", "entropy")
ACTOR_OBJECTIVES = ("sac", "preference")
DISCRIMINATOR_LABELS = ("pairwise", "literal")


@dataclass(frozen=True)
class TrainConfig:
    """Train a policy from preferences (or from the true reward with --method real-reward)."""

    env: str = "Hopper-v5"
    """Gymnasium MuJoCo env id (presets: Swimmer, Hopper, HalfCheetah, Ant, Walker2d; -v5)."""
    method: str = "synthetic-175"
    """Method preset: real-reward, synthetic-175, human-175, human-345, human-100, christiano,
    pebble, surf, gan-50, gan-175 (docs/method.md)."""
    steps: int = 200_000
    """Env steps to train for, summed over all env copies."""
    seed: int = 0
    """Seed of envs, networks, segment sampling and simulated teachers."""
    out: Path | None = None
    """Run directory (default: runs/<env>-<method>-s<seed>). It must not hold another run."""

    # --- feedback (None: the method's preset) ---
    teacher: str | None = None
    """Who answers: oracle, simulated_human or web (a person on the page; default: the method's)."""
    labels_initial: int | None = None
    """Labels asked in the first round (default: the method's)."""
    labels_per_round: int | None = None
    """Labels asked in every later round (default: the method's)."""
    feedback_every: int | None = None
    """Env steps between feedback rounds (default: the method's)."""
    label_budget: int | None = None
    """Most labels asked over the whole run (default: the method's)."""
    query_selection: str | None = None
    """How queries are picked: uniform, disagreement, entropy (default: the method's)."""
    candidates_per_query: int = 10
    """Candidate pairs drawn per query for disagreement/entropy selection."""
    segment_length: int = 50
    """Steps per segment (H); 50 Hopper steps are 0.4 s of simulated time."""
    query_window: int = 50_000
    """Candidate segments come from the most recent this many env steps."""

    # --- B-Pref teacher knobs (None: the teacher's default) ---
    teacher_beta: float | None = None
    """Rationality: P(first preferred) = sigmoid(beta * (R1 - R2)); inf is deterministic."""
    teacher_gamma: float | None = None
    """Myopia: step t of H is weighted gamma^(H-1-t) (1.0: not myopic)."""
    teacher_eps_mistake: float | None = None
    """Probability of flipping an answer."""
    teacher_eps_skip: float | None = None
    """Skip a query when both segments' returns are below eps_skip x the mean segment return."""
    teacher_eps_equal: float | None = None
    """Answer 'equal' when the returns differ by less than eps_equal x the mean segment return."""
    seconds_per_label: float | None = None
    """Human time billed for each simulated-human label (paper: 5 s)."""

    # --- GAN-assisted labeling (gan-50, gan-175) ---
    human_budget: int | None = None
    """Most labels asked of the person in a GAN-assisted run (default: the method's)."""
    discriminator_label: str = "pairwise"
    """Discriminator label: pairwise q = sigmoid((l1 - l2)/T), or literal (eq. 6 as written)."""
    gan_loss_weight: float = 1.0
    """Weight of L_g (the discriminator's labels, eq. 6) beside L_a (the person's, eq. 5)."""
    trust_accuracy: float = 0.7
    """Held-out accuracy on human pairs the discriminator needs before it answers for the person."""
    gan_confidence: float = 0.7
    """The discriminator answers a pair only when its q >= this or q <= 1 - this."""
    unsure_to_human: int = 2
    """Most pairs a round the discriminator is unsure of that go to the person instead."""
    audits_per_round: int = 4
    """Pairs a round answered by both the discriminator and the person, to audit it (half
    where it is least sure, half at random)."""
    drift_threshold: float = 3.0
    """The audits' drift test (a CUSUM of log-likelihood ratios, docs/method.md) fires a
    fine-tune when it exceeds this: lower catches drift sooner and raises more false alarms."""
    person_mistake_rate: float = 0.1
    """How often the drift test assumes the person contradicts their own preference."""
    audit_reserve: float = 0.4
    """Share of --human-budget kept for audits and fine-tunes after trust: the batches that
    train the discriminator towards trust never spend it."""
    finetune_size: int = 25
    """Human labels asked for a fine-tune (or a retry before trust)."""
    flag_threshold: float = 0.9
    """A person's label is flagged as a likely mistake when the discriminator's q contradicts it
    with at least this confidence."""
    flagged_weight: float = 1.0
    """Weight in the reward fit of flagged human labels (1: not down-weighted)."""
    actor_objective: str | None = None
    """sac, or preference (adds the paper's eq. 8 actor term; default: the method's)."""
    preference_weight: float = 0.5
    """Weight of the eq. 8 actor term when --actor-objective preference."""

    absorbing_states: bool = True
    """A fall (termination) leads to an absorbing state whose own r̂, learned from the padding
    of segments that fell, is earned for ever (DAC); --no-absorbing-states bootstraps 0 there,
    as gapref 0.1 did, which makes falling free under a zero-mean r̂. No effect on real-reward."""

    pretrain_steps: int | None = None
    """PEBBLE's unsupervised pre-training: env steps after --learning-starts that maximise the
    k-NN state entropy before the first label is asked, then the critics are reset (default:
    the method's; pebble and surf 5000, others 0)."""
    temporal_crop: float | None = None
    """SURF's temporal cropping: labeled pairs are compared on windows of 'this share' to all of
    the segment, in (0, 1] (default: the method's; surf 0.9, others 1: no cropping)."""
    pseudo_label_threshold: float | None = None
    """SURF's pseudo-labels: a reward-model member fits unlabeled pairs it is at least this
    sure of, in [0.5, 1] (default: the method's; surf 0.99, others off)."""
    pseudo_label_weight: float = 1.0
    """Weight of the pseudo-labeled loss beside the labeled one (SURF's lambda)."""
    unlabeled_ratio: int = 4
    """Unlabeled pairs per labeled pair in a reward-model minibatch (SURF's mu)."""

    # --- networks ---
    nets: str = "default"
    """Network sizes: default (actor and critics 256 256, reward model 256 256,
    discriminator 64 64) or paper (actor 64 64, critics 64, reward model and discriminator
    64 64). The --*-hidden flags override single networks."""
    actor_hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of the actor (default: --nets's)."""
    critic_hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of each of the two critics (default: --nets's)."""
    reward_hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of each reward-model member (default: --nets's)."""
    discriminator_hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of the discriminator (default: --nets's)."""

    # --- reward model ---
    reward_ensemble: int | None = None
    """Members of the reward-model ensemble (default: the method's, 3)."""
    reward_lr: float = 3e-4
    """Adam learning rate of the reward model."""
    reward_epochs: int = 100
    """Most epochs per reward fit (early stopping on held-out labels usually ends sooner)."""
    reward_batch: int = 64
    """Labeled pairs per reward-model minibatch."""

    # --- SAC ---
    batch_size: int = 256
    """SAC minibatch size."""
    learner: str = "sac"
    """The actor-critic: sac (twin critics, target networks) or crossq (batch-renormalised
    critics, no targets, an actor step every 3rd critic step; Bhatt et al. 2024)."""
    lr: float | None = None
    """Learning rate of the actor and the temperature, and of the critics unless --critic-lr
    is given (default: the learner's, sac 3e-4 (the paper's), crossq 1e-3)."""
    critic_lr: float | None = None
    """SAC learning rate of the critics (default: --lr)."""
    init_alpha: float = 1.0
    """SAC's entropy temperature at the start."""
    autotune_alpha: bool = True
    """Tune SAC's temperature toward the target entropy -|A| (--no-autotune-alpha holds it at
    --init-alpha)."""
    gamma: float = 0.99
    """Discount factor (the paper's)."""
    tau: float = 0.005
    """Polyak step of the target critics."""
    learning_starts: int = 5_000
    """Env steps of uniformly random actions before learning (and the first feedback round)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (capped at --steps)."""
    num_envs: int = 6
    """Env copies stepped together (the paper: 6)."""

    # --- a person on the labeling page (--teacher web) ---
    task: str | None = None
    """The behaviour in words, shown on the labeling page (default: the env preset's)."""
    host: str = "127.0.0.1"
    """Address the labeling page binds (another than loopback needs --allow-remote)."""
    port: int = 8765
    """Port of the labeling page."""
    allow_remote: bool = False
    """Allow binding a non-loopback --host (every call still needs the run's token)."""

    # --- crash safety ---
    checkpoint_every: int = 50_000
    """Env steps between checkpoints (one is also written at the end and on Ctrl-C)."""
    resume: Path | None = None
    """Continue the run in this directory from its newest checkpoint, with its saved config."""

    # --- evaluation, logging, machinery ---
    eval_every: int = 10_000
    """Env steps between evaluations of the deterministic policy on the true reward."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    log_every: int = 1_000
    """Env steps between rows of metrics.jsonl."""
    threads: int = 1
    """CPU threads of the JAX (XLA) learner in this process; small nets run fastest on one
    (docs/results.md), and a grid worker always uses one."""
    progress: bool = True
    """Show a progress bar."""


@dataclass(frozen=True)
class Schedule:
    """When and how many labels a run asks for: resolved from a method and overrides."""

    teacher: str | None
    initial: int
    per_round: int
    every: int
    budget: int
    query_selection: str
    ensemble_size: int
    discriminator: bool
    human_budget: int
    actor_objective: str
    pretrain_steps: int = 0
    crop_min: float = 1.0
    pseudo_threshold: float | None = None

    @property
    def uses_preferences(self) -> bool:
        return self.teacher is not None


def resolve_schedule(cfg: TrainConfig) -> Schedule:
    """The label schedule a config implies: its method's preset with the overrides applied."""
    m = METHODS[cfg.method]

    def pick(override: object, default: object) -> object:
        return default if override is None else override

    teacher = m.teacher if m.teacher is None else pick(cfg.teacher, m.teacher)
    return Schedule(
        teacher=teacher,  # type: ignore[arg-type]
        initial=pick(cfg.labels_initial, m.initial),  # type: ignore[arg-type]
        per_round=pick(cfg.labels_per_round, m.per_round),  # type: ignore[arg-type]
        every=pick(cfg.feedback_every, m.every),  # type: ignore[arg-type]
        budget=pick(cfg.label_budget, m.budget),  # type: ignore[arg-type]
        query_selection=pick(cfg.query_selection, m.query_selection),  # type: ignore[arg-type]
        ensemble_size=pick(cfg.reward_ensemble, m.ensemble_size),  # type: ignore[arg-type]
        discriminator=m.discriminator,
        human_budget=pick(cfg.human_budget, m.human_budget),  # type: ignore[arg-type]
        actor_objective=pick(cfg.actor_objective, m.actor_objective),  # type: ignore[arg-type]
        pretrain_steps=pick(cfg.pretrain_steps, m.pretrain_steps),  # type: ignore[arg-type]
        crop_min=pick(cfg.temporal_crop, m.crop_min),  # type: ignore[arg-type]
        pseudo_threshold=pick(cfg.pseudo_label_threshold, m.pseudo_threshold),  # type: ignore[arg-type]
    )


def net_sizes(cfg: TrainConfig) -> NetSizes:
    """The run's network sizes: --nets's, with each --*-hidden flag that was given."""
    preset = NETS[cfg.nets]
    return NetSizes(
        actor=cfg.actor_hidden or preset.actor,
        critic=cfg.critic_hidden or preset.critic,
        reward=cfg.reward_hidden or preset.reward,
        discriminator=cfg.discriminator_hidden or preset.discriminator,
    )


def configure_jax(threads: int) -> None:
    """Set up this process's JAX CPU learner: ``threads`` XLA threads and a compilation cache.

    Must run before JAX is imported (XLA reads its flags once). A thread count the user put
    in XLA_FLAGS is left alone. Compiled updates are kept in JAX's persistent cache
    (``$XDG_CACHE_HOME/gapref/jax``, or ``JAX_COMPILATION_CACHE_DIR`` if set): a run, a
    resumed run or a grid worker then starts in seconds instead of compiling every update
    again.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "intra_op_parallelism_threads" not in flags:
        ours = (
            f"--xla_cpu_multi_thread_eigen={'true' if threads > 1 else 'false'} "
            f"intra_op_parallelism_threads={threads}"
        )
        os.environ["XLA_FLAGS"] = f"{flags} {ours}".strip()
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gapref" / "jax"
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(cache))
    # Cache every compiled update, however quick: a run compiles a few dozen.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


def run_dir(cfg: TrainConfig) -> Path:
    """Where a run writes: ``--out`` or ``runs/<env>-<method>-s<seed>``."""
    return cfg.out if cfg.out is not None else Path("runs") / f"{cfg.env}-{cfg.method}-s{cfg.seed}"


def _names(options: object) -> str:
    return ", ".join(sorted(options))  # type: ignore[call-overload]


def check_env_id(env_id: str) -> gym.envs.registration.EnvSpec:
    """The spec of a Gymnasium MuJoCo env id, or a ConfigError naming the accepted ones."""
    spec = gym.envs.registry.get(env_id)
    mujoco_ids = [k for k, s in gym.envs.registry.items() if "mujoco" in str(s.entry_point)]
    if spec is None or "mujoco" not in str(spec.entry_point):
        hint = _names(ENV_PRESETS)
        raise ConfigError(
            f"--env {env_id!r} is not a Gymnasium MuJoCo env; use one of the presets ({hint}) "
            f"or another of the {len(mujoco_ids)} registered MuJoCo ids, e.g. InvertedPendulum-v5."
        )
    return spec


def validate_train(cfg: TrainConfig, resuming: bool = False) -> None:
    """Raise ConfigError (one sentence) for the first value of ``cfg`` that is not accepted."""
    spec = check_env_id(cfg.env)
    if cfg.method not in METHODS:
        raise ConfigError(f"--method {cfg.method!r} is unknown; accepted: {_names(METHODS)}.")
    if cfg.teacher is not None and cfg.teacher not in TEACHER_NAMES:
        raise ConfigError(
            f"--teacher {cfg.teacher!r} is unknown; accepted: {_names(TEACHER_NAMES)}."
        )
    if cfg.actor_objective is not None and cfg.actor_objective not in ACTOR_OBJECTIVES:
        raise ConfigError(
            f"--actor-objective {cfg.actor_objective!r} is unknown; "
            f"accepted: {_names(ACTOR_OBJECTIVES)}."
        )
    if cfg.discriminator_label not in DISCRIMINATOR_LABELS:
        raise ConfigError(
            f"--discriminator-label {cfg.discriminator_label!r} is unknown; "
            f"accepted: {_names(DISCRIMINATOR_LABELS)}."
        )
    for flag, prob in {
        "--trust-accuracy": cfg.trust_accuracy,
        "--audit-reserve": cfg.audit_reserve,
    }.items():
        if not 0.0 <= prob <= 1.0:
            raise ConfigError(f"{flag} {prob} is not accepted; it must lie in [0, 1].")
    if not 0.0 <= cfg.person_mistake_rate < 0.5:
        raise ConfigError(
            f"--person-mistake-rate {cfg.person_mistake_rate} is not accepted; it must lie "
            f"in [0, 0.5) (at 0.5 a person's answers say nothing)."
        )
    if not (math.isfinite(cfg.drift_threshold) and cfg.drift_threshold > 0):
        raise ConfigError(
            f"--drift-threshold {cfg.drift_threshold} is not accepted; it must be above 0."
        )
    for flag, conf in {
        "--gan-confidence": cfg.gan_confidence,
        "--flag-threshold": cfg.flag_threshold,
    }.items():
        if not 0.5 <= conf <= 1.0:
            raise ConfigError(f"{flag} {conf} is not accepted; it must lie in [0.5, 1].")
    for flag, weight in {
        "--gan-loss-weight": cfg.gan_loss_weight,
        "--flagged-weight": cfg.flagged_weight,
        "--preference-weight": cfg.preference_weight,
    }.items():
        if not (math.isfinite(weight) and weight >= 0):
            raise ConfigError(f"{flag} {weight} is not accepted; it must be 0 or more.")
    for flag, count in {
        "--unsure-to-human": cfg.unsure_to_human,
        "--audits-per-round": cfg.audits_per_round,
    }.items():
        if count < 0:
            raise ConfigError(f"{flag} {count} is not accepted; it must be 0 or more.")
    if cfg.query_selection is not None and cfg.query_selection not in QUERY_SELECTIONS:
        raise ConfigError(
            f"--query-selection {cfg.query_selection!r} is unknown; "
            f"accepted: {_names(QUERY_SELECTIONS)}."
        )
    positive = {
        "--steps": cfg.steps,
        "--segment-length": cfg.segment_length,
        "--num-envs": cfg.num_envs,
        "--batch-size": cfg.batch_size,
        "--eval-every": cfg.eval_every,
        "--eval-episodes": cfg.eval_episodes,
        "--log-every": cfg.log_every,
        "--reward-epochs": cfg.reward_epochs,
        "--reward-batch": cfg.reward_batch,
        "--buffer-size": cfg.buffer_size,
        "--candidates-per-query": cfg.candidates_per_query,
        "--query-window": cfg.query_window,
        "--threads": cfg.threads,
        "--labels-initial": cfg.labels_initial,
        "--labels-per-round": cfg.labels_per_round,
        "--feedback-every": cfg.feedback_every,
        "--label-budget": cfg.label_budget,
        "--reward-ensemble": cfg.reward_ensemble,
        "--human-budget": cfg.human_budget,
        "--finetune-size": cfg.finetune_size,
        "--checkpoint-every": cfg.checkpoint_every,
    }
    for flag, value in positive.items():
        if value is not None and value <= 0:
            raise ConfigError(f"{flag} {value} is not accepted; it must be a positive integer.")
    if cfg.seed < 0:
        raise ConfigError(f"--seed {cfg.seed} is not accepted; it must be 0 or more.")
    if cfg.learning_starts < 0:
        raise ConfigError(f"--learning-starts {cfg.learning_starts} must be 0 or more.")
    for flag, rate in {
        "--lr": cfg.lr,
        "--critic-lr": cfg.critic_lr,
        "--reward-lr": cfg.reward_lr,
        "--init-alpha": cfg.init_alpha,
    }.items():
        if rate is not None and not (math.isfinite(rate) and rate > 0):
            raise ConfigError(f"{flag} {rate} is not accepted; it must be a positive number.")
    if not 0.0 < cfg.gamma <= 1.0:
        raise ConfigError(f"--gamma {cfg.gamma} is not accepted; it must lie in (0, 1].")
    if not 0.0 < cfg.tau <= 1.0:
        raise ConfigError(f"--tau {cfg.tau} is not accepted; it must lie in (0, 1].")
    if cfg.learner not in LEARNERS:
        raise ConfigError(f"--learner {cfg.learner!r} is unknown; accepted: {_names(LEARNERS)}.")
    if cfg.nets not in NETS:
        raise ConfigError(f"--nets {cfg.nets!r} is unknown; accepted: {_names(NETS)}.")
    for flag, sizes in {
        "--actor-hidden": cfg.actor_hidden,
        "--critic-hidden": cfg.critic_hidden,
        "--reward-hidden": cfg.reward_hidden,
        "--discriminator-hidden": cfg.discriminator_hidden,
    }.items():
        if sizes is not None and (not sizes or any(s <= 0 for s in sizes)):
            raise ConfigError(f"{flag} {list(sizes)} is not accepted; give positive layer sizes.")
    if cfg.steps <= cfg.learning_starts:
        raise ConfigError(
            f"--steps {cfg.steps} is not above --learning-starts {cfg.learning_starts}: the run "
            "would take random actions only and ask no label; pass more --steps or a lower "
            "--learning-starts."
        )
    if cfg.pretrain_steps is not None and cfg.pretrain_steps < 0:
        raise ConfigError(f"--pretrain-steps {cfg.pretrain_steps} must be 0 or more.")
    if cfg.temporal_crop is not None and not 0.0 < cfg.temporal_crop <= 1.0:
        raise ConfigError(
            f"--temporal-crop {cfg.temporal_crop} is not accepted; it must lie in (0, 1] "
            f"(the shortest crop's share of the segment; 1: no cropping)."
        )
    if cfg.pseudo_label_threshold is not None and not 0.5 <= cfg.pseudo_label_threshold <= 1.0:
        raise ConfigError(
            f"--pseudo-label-threshold {cfg.pseudo_label_threshold} is not accepted; it must "
            f"lie in [0.5, 1]."
        )
    if not (math.isfinite(cfg.pseudo_label_weight) and cfg.pseudo_label_weight >= 0):
        raise ConfigError(
            f"--pseudo-label-weight {cfg.pseudo_label_weight} is not accepted; it must be 0 "
            f"or more."
        )
    if cfg.unlabeled_ratio < 1:
        raise ConfigError(f"--unlabeled-ratio {cfg.unlabeled_ratio} must be 1 or more.")
    schedule = resolve_schedule(cfg)
    first_label = cfg.learning_starts + schedule.pretrain_steps
    if schedule.uses_preferences and cfg.steps <= first_label:
        raise ConfigError(
            f"--steps {cfg.steps} is not above --learning-starts plus --pretrain-steps "
            f"({cfg.learning_starts} + {schedule.pretrain_steps}): no label would ever be "
            f"asked; pass more --steps or fewer --pretrain-steps."
        )
    for flag, eps in {
        "--teacher-eps-mistake": cfg.teacher_eps_mistake,
        "--teacher-eps-skip": cfg.teacher_eps_skip,
        "--teacher-eps-equal": cfg.teacher_eps_equal,
    }.items():
        if eps is not None and not 0.0 <= eps <= 1.0:
            raise ConfigError(f"{flag} {eps} is not accepted; it must lie in [0, 1].")
    if cfg.teacher_beta is not None and not cfg.teacher_beta > 0:
        raise ConfigError(
            f"--teacher-beta {cfg.teacher_beta} must be positive (inf: deterministic)."
        )
    if cfg.teacher_gamma is not None and not 0.0 < cfg.teacher_gamma <= 1.0:
        raise ConfigError(f"--teacher-gamma {cfg.teacher_gamma} must lie in (0, 1].")
    if cfg.seconds_per_label is not None and not (
        math.isfinite(cfg.seconds_per_label) and cfg.seconds_per_label >= 0
    ):
        raise ConfigError(f"--seconds-per-label {cfg.seconds_per_label} must be 0 or more seconds.")
    check_host(cfg.host, cfg.port, cfg.allow_remote)
    max_len = spec.max_episode_steps
    if max_len is not None and cfg.segment_length > max_len:
        raise ConfigError(
            f"--segment-length {cfg.segment_length} is longer than an episode of {cfg.env} can "
            f"be ({max_len} steps); use at most {max_len}."
        )
    out = run_dir(cfg)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a directory; choose another path.")
    if not resuming and RunDir(out).is_run():
        raise ConfigError(
            f"--out {out} holds another run; choose a new directory, or continue that run "
            f"with --resume {out}."
        )


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only: ``localhost`` or a loopback IP address."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # any other hostname may resolve to another machine


def check_host(host: str, port: int, allow_remote: bool) -> None:
    """ConfigError unless the labeling page's address is loopback or explicitly allowed."""
    if not 0 < port < 65536:
        raise ConfigError(f"--port {port} is not accepted; use a port from 1 to 65535.")
    if not is_loopback(host) and not allow_remote:
        raise ConfigError(
            f"--host {host} is not a loopback address; pass --allow-remote to serve the labeling "
            f"page to other machines (every call still needs the run's token)."
        )


def task_of(cfg: TrainConfig) -> str:
    """The task sentence shown to a person: --task, else the env preset's."""
    if cfg.task:
        return cfg.task
    preset = ENV_PRESETS.get(cfg.env)
    return preset.task if preset else f"do well at {cfg.env}"


@dataclass(frozen=True)
class LabelConfig:
    """Serve the labeling page for an existing run (a person answers its pending queries)."""

    run: Annotated[Path, tyro.conf.Positional]
    """Run directory of a gapref train run."""
    host: str = "127.0.0.1"
    """Address to bind (another than loopback needs --allow-remote)."""
    port: int = 8765
    """Port to bind."""
    allow_remote: bool = False
    """Allow a non-loopback --host (every call still needs the printed token)."""


def resume_config(run: Path) -> TrainConfig:
    """The saved config of the run in ``run``, to continue it; ConfigError if there is none."""
    saved = RunDir(run).config
    if not saved.is_file():
        raise ConfigError(
            f"--resume {run}: {saved} does not exist; pass the directory of a gapref train run."
        )
    try:
        data = json.loads(saved.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"--resume {run}: {saved} is unreadable ({err}).") from None
    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    values: dict[str, object] = {}
    for key, value in data.items():
        if key not in fields:
            continue  # e.g. the resolved schedule, which is derived again
        if key.endswith("hidden") and value is not None:
            value = tuple(value)
        elif isinstance(value, str) and value in ("inf", "-inf", "nan"):
            value = float(value)
        values[key] = value
    values["out"] = run
    values["resume"] = None
    try:
        return TrainConfig(**values)  # type: ignore[arg-type]
    except TypeError as err:
        raise ConfigError(f"--resume {run}: {saved} does not match this gapref ({err}).") from None


def to_json(cfg: object) -> dict[str, object]:
    """A dataclass as JSON-ready data (paths as strings, inf as the string 'inf')."""

    def clean(v: object) -> object:
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        if isinstance(v, tuple | list):
            return [clean(x) for x in v]
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        return v

    return clean(dataclasses.asdict(cfg))  # type: ignore[call-overload, return-value]


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate a saved policy on the true reward."""

    run: Annotated[Path, tyro.conf.Positional]
    """Run directory of a finished (or checkpointed) training run."""
    episodes: int = 10
    """Episodes to run with the deterministic policy."""
    seed: int = 12345
    """Seed of the evaluation episodes."""
    checkpoint: str = "final"
    """Checkpoint name under RUN/checkpoints (without .pt)."""
    video: Path | None = None
    """Also write an MP4 of the first episode here, to watch what was learned."""


@dataclass(frozen=True)
class ExportConfig:
    """Copy a run's labels to a file, safe while the run trains (no need to open the store)."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory of a gapref train run (finished or still training)."""
    out: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="OUT")]
    """File to write: every label with its query, segments' ids, source, seconds, labeler, time."""
    format: str = "auto"
    """jsonl (JSON Lines), csv, or auto: from OUT's suffix (.jsonl or .csv)."""
    overwrite: bool = False
    """Replace OUT if it exists (it is replaced whole, never half-written)."""
