"""Every check of a command's flags before anything runs: one sentence naming the bad value
and what is accepted (a :class:`~gapref.config.ConfigError`), never a traceback."""

from __future__ import annotations

import ipaddress
import math

import gymnasium as gym

from gapref.config import (
    TEACHER_NAMES,
    ConfigError,
    TrainConfig,
    resolve_schedule,
    run_dir,
)
from gapref.presets import (
    ACTOR_OBJECTIVES,
    DISCRIMINATOR_LABELS,
    ENV_PRESETS,
    LEARNERS,
    METHODS,
    NETS,
    QUERY_SELECTIONS,
)
from gapref.rundir import RunDir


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
    if cfg.learner is not None and cfg.learner not in LEARNERS:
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
