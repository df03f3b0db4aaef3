"""Configuration: one frozen dataclass per command (presets in gapref.presets, checks in
gapref.validate).

``gapref train``'s :class:`TrainConfig` is assembled from the components' configs, each
beside its code (the feedback loop's, the teacher knobs, the reward model's, the
discriminator's, the router's, the learner's, the labeling page's, its clips'), with flat
flags: every setting keeps one flag name (``--reward-lr``, not ``--reward.lr``) and one
default, written where the component is. A preset is a partial config by flag names, applied
with :func:`override`; :func:`train_config` applies those ``--nets``, ``--learner`` and
``--method`` name, then the settings given. The docstring under each field is its
``--help`` line (read by tyro). Values that follow from a config (a run's directory, its
task sentence) are computed by functions here, never by mutating a config.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, NamedTuple, get_type_hints

import gymnasium
import tyro
from gymnasium.envs.registration import spec as gym_spec

from gapref.behaviours import Behaviour, named, resolve, task_sentence
from gapref.errors import ConfigError
from gapref.feedback.config import SCRIPTED_SEGMENT_STEPS, FeedbackConfig
from gapref.feedback.router import RouterConfig
from gapref.preference.discriminator import DiscriminatorConfig
from gapref.preference.reward_config import RewardModelConfig
from gapref.presets import LEARNERS, METHODS, NETS, PERSON_METHOD
from gapref.rl.spec import SACConfig
from gapref.rundir import RunDir, env_dir_name
from gapref.teachers import TEACHERS, ClipConfig, PageConfig, TeacherKnobs, needs_of

TEACHER_NAMES = tuple(TEACHERS)

DEFAULT_LEARNER = "crossq"
"""The learner of a run that names none (except with --nets paper: sac, the paper's)."""

_Flat = tyro.conf.OmitArgPrefixes


@dataclass(frozen=True)
class TrainConfig:
    """Train a policy from preferences (or from the true reward with --method real-reward).

    Make one with :func:`train_config` (or the command line), which applies the presets
    --nets, --learner and --method name; built directly, it applies none.
    """

    env: str = "Hopper-v5"
    """Gymnasium MuJoCo env id (presets: Swimmer, Hopper, HalfCheetah, Ant, Walker2d; -v5)."""
    method: str = "synthetic-175"
    """Method preset: real-reward, behaviour-reward, synthetic-175, human-175, human-345,
    oracle-700, human-100, human-250, oracle-100, christiano, pebble, surf, gan-50, gan-175
    (docs/method.md); its settings are the defaults below, and a flag given wins over them."""
    steps: int = 200_000
    """Env steps to train for, summed over all env copies."""
    seed: int = 0
    """Seed of envs, networks, segment sampling and simulated teachers."""
    out: Path | None = None
    """Run directory (default: runs/<env>-<method>-s<seed>). It must not hold another run."""
    behaviour: str | None = None
    """Teach a behaviour that no env rewards: hopper-backflip, hopper-jump-in-place,
    cheetah-run-backward or walker-flip (docs/behaviours.md). Its score replaces the env's
    reward for the simulated teachers, the evaluation and the report; --env defaults to its
    env, and --method behaviour-reward is the learner on its score."""
    behaviour_fn: str | None = None
    """Your own behaviour: path/to/file.py:NAME or package.module:NAME, a function
    score(obs, action, next_obs, data) -> float (data: MuJoCo's MjData after the step) or a
    gapref.behaviours.Behaviour; it runs on --env, and --task is its sentence on the page."""
    nets: str = "default"
    """Network sizes: default (actor and critics 256 256, reward model 256 256, discriminator
    64 64), paper (actor 64 64, critics 64, reward model and discriminator 64 64) or tiny
    (every network 32 32: checks a set-up end to end quickly, and learns little). The
    --*-hidden flags override single networks."""
    learner: str = DEFAULT_LEARNER
    """The actor-critic: crossq (batch-renormalised critics, no targets, an actor step every
    3rd critic step; Bhatt et al. 2024) or sac (twin critics, target networks: the paper's).
    Default: crossq, which learns several times faster per env step
    (docs/experiments/learner.md), and sac with --nets paper, the paper as written."""

    feedback: Annotated[FeedbackConfig, _Flat] = FeedbackConfig()
    knobs: Annotated[TeacherKnobs, _Flat] = TeacherKnobs()
    reward: Annotated[RewardModelConfig, _Flat] = RewardModelConfig()
    discriminator: Annotated[DiscriminatorConfig, _Flat] = DiscriminatorConfig()
    router: Annotated[RouterConfig, _Flat] = RouterConfig()
    sac: Annotated[SACConfig, _Flat] = SACConfig(**LEARNERS[DEFAULT_LEARNER])  # type: ignore[arg-type]
    page: Annotated[PageConfig, _Flat] = PageConfig()
    clips: Annotated[ClipConfig, _Flat] = ClipConfig()

    learning_starts: int = 5_000
    """Env steps of uniformly random actions before learning (and the first feedback round)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (capped at --steps)."""
    num_envs: int = 6
    """Env copies stepped together (the paper: 6)."""
    checkpoint_every: int = 50_000
    """Env steps between checkpoints (one is also written at the end and on Ctrl-C)."""
    resume: Path | None = None
    """Continue the run in this directory from its newest checkpoint, with its saved config
    (other flags beside it are refused, but --progress / --no-progress)."""
    eval_every: int = 10_000
    """Env steps between evaluations of the deterministic policy on the true reward."""
    eval_episodes: int = 5
    """Episodes per evaluation."""
    log_every: int = 1_000
    """Env steps between rows of metrics.jsonl."""
    threads: int = 1
    """CPU threads of the JAX (XLA) learner in this process; small nets run fastest on one
    (docs/experiments/speed.md), and a grid worker always uses one. The run keeps to this
    many cores, since XLA's thread pool (and so a run's rounding) follows the cores it may
    use: the same seed gives the same run for the same --threads."""
    progress: bool = True
    """Show a progress bar."""


#: The components of a TrainConfig, by field.
COMPONENTS = ("feedback", "knobs", "reward", "discriminator", "router", "sac", "page", "clips")


class Setting(NamedTuple):
    """Where a flat setting of ``gapref train`` lives: ``cfg.<part>.<field>`` (``part`` None:
    ``cfg.<field>``), and its type."""

    part: str | None
    field: str
    hint: Any


def _flag_name(field: str, hint: Any) -> str:
    for meta in getattr(hint, "__metadata__", ()):
        if getattr(meta, "name", None):
            return str(meta.name)
    return field


@functools.cache
def settings() -> dict[str, Setting]:
    """Every setting of ``gapref train`` by its flag name, underscored (``reward_lr``)."""
    table: dict[str, Setting] = {}
    plain = get_type_hints(TrainConfig)
    for field in dataclasses.fields(TrainConfig):
        if field.name not in COMPONENTS:
            table[field.name] = Setting(None, field.name, plain[field.name])
            continue
        cls = plain[field.name]
        extras, hints = get_type_hints(cls, include_extras=True), get_type_hints(cls)
        for leaf in dataclasses.fields(cls):
            name = _flag_name(leaf.name, extras[leaf.name])
            assert name not in table, f"two settings are called {name}"
            table[name] = Setting(field.name, leaf.name, hints[leaf.name])
    return table


def unknown_setting(name: str) -> str:
    return f"{name!r} is not a setting of gapref train (see gapref train --help, e.g. eval_every)"


def override(cfg: TrainConfig, **values: object) -> TrainConfig:
    """``cfg`` with the settings named by flag (``reward_lr=1e-3``) replaced.

    Raises:
        ConfigError: for a name that is no setting.
    """
    table = settings()
    parts: dict[str | None, dict[str, object]] = {}
    for name, value in values.items():
        if name not in table:
            raise ConfigError(f"{unknown_setting(name)}.")
        where = table[name]
        parts.setdefault(where.part, {})[where.field] = value
    top = parts.pop(None, {})
    for part, changes in parts.items():
        assert part is not None
        top[part] = dataclasses.replace(getattr(cfg, part), **changes)
    return dataclasses.replace(cfg, **top)  # type: ignore[arg-type]


def to_flat(cfg: TrainConfig) -> dict[str, object]:
    """Every setting of ``cfg`` by its flag name (what ``config.json`` holds)."""
    return {
        name: getattr(cfg if where.part is None else getattr(cfg, where.part), where.field)
        for name, where in settings().items()
    }


def names_of(options: object) -> str:
    """The accepted names, sorted, for a one-sentence error."""
    return ", ".join(sorted(options))  # type: ignore[call-overload]


def check_preset_names(method: str, nets: str, learner: str) -> None:
    """ConfigError (one sentence) for a method, nets or learner preset that is unknown."""
    for flag, name, table in (
        ("--method", method, METHODS),
        ("--nets", nets, NETS),
        ("--learner", learner, LEARNERS),
    ):
        if name not in table:
            raise ConfigError(f"{flag} {name!r} is unknown; accepted: {names_of(table)}.")


def presets_of(values: dict[str, Any]) -> dict[str, object]:
    """The preset settings that the ``nets``, ``learner`` and ``method`` in ``values`` name
    (the defaults where absent; :data:`gapref.presets.PERSON_METHOD` for ``teacher="web"``
    without a method), merged in that order.

    Raises:
        ConfigError: for a preset name that is unknown.
    """
    method = values.get("method") or (
        PERSON_METHOD if needs_of(values.get("teacher")).page else TrainConfig.method
    )  # a person on the page without a --method: the schedule the evidence recommends
    nets = values.get("nets") or TrainConfig.nets
    learner = values.get("learner") or ("sac" if nets == "paper" else DEFAULT_LEARNER)
    check_preset_names(method, nets, learner)
    merged = NETS[nets] | LEARNERS[learner] | METHODS[method] | env_defaults(values)
    return merged | {"method": method, "nets": nets, "learner": learner}


def env_defaults(values: dict[str, Any]) -> dict[str, object]:
    """Settings the env in ``values`` implies where no flag sets them: same-episode pairs
    where every segment would be a whole episode, i.e. its time limit is at most the scripted
    teachers' segment (Reacher-v5: 50 steps) and neither ``segment_length`` nor a person on
    the page (whose clips would be a fifth of a second) is given. Two whole episodes with goals
    of their own differ mostly by where the goal fell (docs/experiments/reward-inputs.md)."""
    env = values.get("env") or TrainConfig.env
    if values.get("segment_length") is not None or needs_of(values.get("teacher")).page:
        return {}
    try:
        limit = gym_spec(env).max_episode_steps
    except gymnasium.error.Error:
        return {}  # an unknown env id: the run's checks name it
    if limit is not None and limit <= SCRIPTED_SEGMENT_STEPS:
        return {"same_episode_pairs": True}
    return {}


def train_config(**values: Any) -> TrainConfig:
    """A TrainConfig: the defaults, then the presets that ``nets``, ``learner`` and ``method``
    name, then ``values`` (settings by flag name, e.g. ``train_config(method="gan-50",
    reward_lr=1e-3)``).

    Raises:
        ConfigError: for an unknown preset or setting.
    """
    presets = presets_of(values)
    given = {k: v for k, v in values.items() if k not in ("method", "nets", "learner")}
    if given.get("behaviour") and "env" not in given:
        given["env"] = named(str(given["behaviour"])).env  # a named behaviour knows its env
    return override(TrainConfig(), **(presets | given))


def run_dir(cfg: TrainConfig) -> Path:
    """Where a run writes: ``--out`` or ``runs/<env>-<method>-s<seed>``."""
    if cfg.out is not None:
        return cfg.out
    return Path("runs") / f"{env_dir_name(cfg.env)}-{cfg.method}-s{cfg.seed}"


def behaviour_of(cfg: TrainConfig) -> Behaviour | None:
    """The behaviour a run teaches (None: the env's own reward); ConfigError, one sentence,
    for a name or a --behaviour-fn that cannot be loaded."""
    return resolve(cfg.behaviour, cfg.behaviour_fn, cfg.env, cfg.page.task)


def task_of(cfg: TrainConfig) -> str:
    """The task sentence shown to a person (:func:`gapref.behaviours.task_sentence`)."""
    return task_sentence(cfg.page.task, cfg.behaviour, cfg.behaviour_fn, cfg.env)


def resume_config(run: Path) -> TrainConfig:
    """The saved config of the run in ``run``, to continue it; ConfigError if there is none.

    A setting saved as None takes its preset's value: runs of gapref before the component
    configs saved None for "the method's" (the labels, the ensemble, the actor objective).
    """
    saved = RunDir(run).config
    if not saved.is_file():
        raise ConfigError(
            f"--resume {run}: {saved} does not exist; pass the directory of a gapref train run."
        )
    try:
        data = json.loads(saved.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"--resume {run}: {saved} is unreadable ({err}).") from None
    table = settings()
    values: dict[str, object] = {}
    for key, value in data.items():
        if key not in table or value is None:
            continue  # e.g. the resolved schedule older runs saved, which is derived again
        if isinstance(value, list):
            value = tuple(value)
        elif isinstance(value, str) and value in ("inf", "-inf", "nan"):
            value = float(value)
        values[key] = value
    if "learner" not in data:
        values["learner"] = "sac"  # saved before --learner existed: it trained with SAC
    # Saved before these existed: raw reward inputs, rounds by --feedback-every alone.
    if "reward_input_norm" not in data:
        values["reward_input_norm"] = False
    if "feedback_episodes" not in data:
        values["feedback_episodes"] = None
    values["out"] = run
    values["resume"] = None
    try:
        return train_config(**values)
    except (TypeError, ConfigError) as err:
        raise ConfigError(f"--resume {run}: {saved} does not match this gapref ({err}).") from None


def to_json(value: object) -> Any:
    """Data as JSON-ready data (paths as strings, inf as the string 'inf'); a TrainConfig as
    its flat settings."""
    if isinstance(value, TrainConfig):
        return to_json(to_flat(value))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_json(dataclasses.asdict(value))
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, tuple | list):
        return [to_json(x) for x in value]
    if isinstance(value, dict):
        return {k: to_json(x) for k, x in value.items()}
    return value
