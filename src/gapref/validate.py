"""Every check of a command's flags before anything runs: one sentence naming the bad value
and what is accepted (a :class:`~gapref.config.ConfigError`), never a traceback."""

from __future__ import annotations

import math

import gymnasium as gym

from gapref import dmc
from gapref.behaviours import BEHAVIOURS
from gapref.checks import AT_LEAST_ZERO, POSITIVE, check_ranges
from gapref.config import (
    TEACHER_NAMES,
    ConfigError,
    TrainConfig,
    behaviour_of,
    check_preset_names,
    names_of,
    run_dir,
)
from gapref.data.segments import SELECTORS
from gapref.envs import make_env
from gapref.feedback.config import SAME_EPISODE_SPAN
from gapref.feedback.router import AUDIT_PAIRS
from gapref.preference.denoise import DENOISERS
from gapref.preference.discriminator import LABEL_FORMS
from gapref.presets import (
    ACTOR_OBJECTIVES,
    ENV_PRESETS,
    METHODS,
)
from gapref.rundir import RunDir
from gapref.teachers import ClipConfig, needs_of


def check_env_id(env_id: str) -> gym.envs.registration.EnvSpec:
    """The spec of a Gymnasium MuJoCo env id or a Control Suite id (:mod:`gapref.dmc`), or a
    ConfigError naming the accepted ones."""
    if dmc.is_dmc(env_id):
        return dmc.check_id(env_id)
    spec = gym.envs.registry.get(env_id)
    mujoco_ids = [k for k, s in gym.envs.registry.items() if "mujoco" in str(s.entry_point)]
    if spec is None or "mujoco" not in str(spec.entry_point):
        hint = names_of(ENV_PRESETS)
        raise ConfigError(
            f"--env {env_id!r} is not a Gymnasium MuJoCo env; use one of the presets ({hint}) "
            f"or another of the {len(mujoco_ids)} registered MuJoCo ids, e.g. InvertedPendulum-v5, "
            "or a DeepMind Control Suite id, e.g. dm_control/walker-walk-v0."
        )
    return spec


TRAIN_RANGES = {
    "steps": POSITIVE,
    "num_envs": POSITIVE,
    "eval_every": POSITIVE,
    "eval_episodes": POSITIVE,
    "log_every": POSITIVE,
    "buffer_size": POSITIVE,
    "threads": POSITIVE,
    "checkpoint_every": POSITIVE,
    "seed": AT_LEAST_ZERO,
    "learning_starts": AT_LEAST_ZERO,
}
"""What the run's own numbers accept (its components' are beside their fields)."""


def _check_names(cfg: TrainConfig) -> None:
    """The named choices: method, teacher, learner objective, discriminator label, selector,
    audits."""
    fb = cfg.feedback
    check_preset_names(cfg.method, cfg.nets, cfg.learner)
    if METHODS[cfg.method].get("teacher", True) is None and fb.teacher is not None:
        raise ConfigError(
            f"--teacher {fb.teacher} is not used by --method {cfg.method}, which trains on the "
            f"true reward and asks no label; choose a preference method (e.g. synthetic-175)."
        )
    choices = {
        "--teacher": (fb.teacher, TEACHER_NAMES),
        "--actor-objective": (cfg.sac.actor_objective, ACTOR_OBJECTIVES),
        "--discriminator-label": (cfg.discriminator.label_form, LABEL_FORMS),
        "--query-selection": (fb.query_selection, tuple(SELECTORS)),
        "--audit-pairs": (cfg.router.audit_pairs, AUDIT_PAIRS),
        "--reward-denoise": (cfg.reward.denoise, tuple(DENOISERS)),
    }
    for flag, (chosen, accepted) in choices.items():
        if chosen is not None and chosen not in accepted:
            raise ConfigError(f"{flag} {chosen!r} is unknown; accepted: {names_of(accepted)}.")


def _check_numbers(cfg: TrainConfig) -> None:
    """Every number against its range, each component's beside its fields (their ``RANGES``,
    :mod:`gapref.checks`); one sentence naming the first out of range."""
    sac, reward, disc = cfg.sac, cfg.reward, cfg.discriminator
    cfg.feedback.check()  # its label counts only where labels are asked
    for component in (cfg.router, sac, reward, disc, cfg.knobs):
        check_ranges(component)
    check_ranges(cfg, TRAIN_RANGES)
    for flag, sizes in {
        "--actor-hidden": sac.actor_hidden,
        "--critic-hidden": sac.critic_hidden,
        "--reward-hidden": reward.hidden,
        "--discriminator-hidden": disc.hidden,
    }.items():
        if not sizes or any(s <= 0 for s in sizes):
            raise ConfigError(f"{flag} {list(sizes)} is not accepted; give positive layer sizes.")


def check_behaviour(cfg: TrainConfig) -> None:
    """ConfigError (one sentence) for a behaviour that cannot be loaded, that runs on another
    env, whose score is not a finite float on a few random steps, or a method that does not
    fit it."""
    behaviour = behaviour_of(cfg)
    if behaviour is None:
        if cfg.method == "behaviour-reward":
            raise ConfigError(
                "--method behaviour-reward learns a behaviour's score; name one with --behaviour "
                f"({names_of(BEHAVIOURS)}) or --behaviour-fn, or use --method real-reward."
            )
        return
    if cfg.method == "real-reward":
        raise ConfigError(
            f"--method real-reward learns {cfg.env}'s own reward, not {behaviour.name!r}; use "
            "--method behaviour-reward for the learner on the behaviour's score."
        )
    if behaviour.env != cfg.env:
        flag = "--behaviour" if cfg.behaviour else "--behaviour-fn"
        fix = "drop --env or pass" if cfg.behaviour else "pass"  # only a name picks the env
        raise ConfigError(
            f"{flag} {behaviour.name!r} runs on {behaviour.env}, not --env {cfg.env}; {fix} "
            f"--env {behaviour.env}."
        )
    env = make_env(cfg.env, behaviour=behaviour)
    try:
        env.reset(seed=cfg.seed)
        env.action_space.seed(cfg.seed)
        for _ in range(5):  # a score that raises or is not finite: BehaviourError
            env.step(env.action_space.sample())
    finally:
        env.close()


def validate_train(cfg: TrainConfig, resuming: bool = False) -> None:
    """Raise ConfigError (one sentence) for the first value of ``cfg`` that is not accepted."""
    spec = check_env_id(cfg.env)
    _check_names(cfg)
    check_behaviour(cfg)
    _check_numbers(cfg)
    fb = cfg.feedback
    if cfg.steps <= cfg.learning_starts:
        raise ConfigError(
            f"--steps {cfg.steps} is not above --learning-starts {cfg.learning_starts}: the run "
            "would take random actions only and ask no label; pass more --steps or a lower "
            "--learning-starts."
        )
    first_label = cfg.learning_starts + fb.pretrain_steps
    if fb.uses_preferences and cfg.steps <= first_label:
        raise ConfigError(
            f"--steps {cfg.steps} is not above --learning-starts plus --pretrain-steps "
            f"({cfg.learning_starts} + {fb.pretrain_steps}): no label would ever be "
            f"asked; pass more --steps or fewer --pretrain-steps."
        )
    if cfg.reward.warm_start and not (fb.uses_preferences and fb.pretrain_steps):
        raise ConfigError(
            f"--reward-warm-start {cfg.reward.warm_start} fits r̂ to PEBBLE's pre-training "
            "reward, so it needs a preference-taught run with --pretrain-steps above 0 (the "
            "pebble and surf presets pre-train 5000 steps); pass --pretrain-steps or drop it."
        )
    if cfg.reward.augmentations > 1 and cfg.reward.crop_min >= 1.0:
        raise ConfigError(
            f"--reward-augmentations {cfg.reward.augmentations} copies each labeled pair onto "
            "its own temporal crop, so it needs --temporal-crop below 1 (QPA and SURF: 0.9); "
            "with whole segments every copy would be the same pair."
        )
    cfg.page.check()
    if cfg.page.second_opinions > 0 and not needs_of(fb.teacher).page:
        raise ConfigError(
            f"--second-opinions {cfg.page.second_opinions:g} asks people on the labeling page; "
            "it needs --teacher web (or serve the page with gapref label --second-opinions)."
        )
    if not (math.isfinite(cfg.clips.clip_fps) and cfg.clips.clip_fps > 0):
        raise ConfigError(
            f"--clip-fps {cfg.clips.clip_fps} is not accepted; it must be a positive number of "
            "frames a second."
        )
    if cfg.clips != ClipConfig() and not needs_of(fb.teacher).page:
        raise ConfigError(
            "--clip-fps, --clip-shadows and --clip-reflections shape the clips a person sees on "
            "the labeling page; they need --teacher web."
        )
    if fb.segment_length is not None and fb.segment_length <= 0:
        raise ConfigError(
            f"--segment-length {fb.segment_length} is not accepted; it must be a positive integer."
        )
    max_len = spec.max_episode_steps
    if max_len is not None and fb.segment_length is not None and fb.segment_length > max_len:
        raise ConfigError(
            f"--segment-length {fb.segment_length} is longer than an episode of {cfg.env} can "
            f"be ({max_len} steps); use at most {max_len}."
        )
    if (
        fb.same_episode_pairs
        and max_len is not None
        and fb.segment_length is not None
        and SAME_EPISODE_SPAN * fb.segment_length > max_len
    ):
        raise ConfigError(
            f"--segment-length {fb.segment_length} is too long for --same-episode-pairs: both "
            f"segments are cut from {SAME_EPISODE_SPAN} segment lengths of one episode of "
            f"{cfg.env} ({max_len} steps); use at most {max_len // SAME_EPISODE_SPAN}."
        )
    out = run_dir(cfg)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a directory; choose another path.")
    if not resuming and RunDir(out).is_run():
        raise ConfigError(
            f"--out {out} holds another run; choose a new directory, or continue that run "
            f"with --resume {out}."
        )
