"""Configuration: one frozen dataclass per command (presets in gapref.presets, checks in
gapref.validate).

The docstring under each field is its ``--help`` line (read by tyro). Values that follow from
a config (the label schedule a method implies, a run's directory) are computed by functions
here, never by mutating a config.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from gapref.presets import ENV_PRESETS, METHODS, NETS, NetSizes
from gapref.rundir import RunDir
from gapref.teachers import TEACHERS


class ConfigError(ValueError):
    """A value a user gave is not accepted; the message is one sentence saying which and why."""


TEACHER_NAMES = tuple(TEACHERS)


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
    learner: str | None = None
    """The actor-critic: crossq (batch-renormalised critics, no targets, an actor step every
    3rd critic step; Bhatt et al. 2024) or sac (twin critics, target networks: the paper's).
    Default: crossq, which learns several times faster per env step (docs/results.md), and
    sac with --nets paper, the paper as written."""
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


def learner_of(cfg: TrainConfig) -> str:
    """The run's learner: --learner, else crossq, or sac for the paper's networks."""
    if cfg.learner is not None:
        return cfg.learner
    return "sac" if cfg.nets == "paper" else "crossq"


def net_sizes(cfg: TrainConfig) -> NetSizes:
    """The run's network sizes: --nets's, with each --*-hidden flag that was given."""
    preset = NETS[cfg.nets]
    return NetSizes(
        actor=cfg.actor_hidden or preset.actor,
        critic=cfg.critic_hidden or preset.critic,
        reward=cfg.reward_hidden or preset.reward,
        discriminator=cfg.discriminator_hidden or preset.discriminator,
    )


def run_dir(cfg: TrainConfig) -> Path:
    """Where a run writes: ``--out`` or ``runs/<env>-<method>-s<seed>``."""
    return cfg.out if cfg.out is not None else Path("runs") / f"{cfg.env}-{cfg.method}-s{cfg.seed}"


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
    if "learner" not in data:
        values["learner"] = "sac"  # saved before --learner existed: it trained with SAC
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
