"""Behaviours: what the teacher scores when it is not the env's own reward.

A behaviour is a score over one step of the simulated robot. :func:`gapref.envs.make_env`
wraps the env in :class:`gapref.envs.BehaviourReward`, which returns the behaviour's score
where the env's reward was, so the scripted teachers, the evaluation, the report and the
reward model's accuracy all read it with no special case. The env's own reward travels on in
``info["env_reward"]``, and each step's share of the behaviour's success measure in
``info["behaviour_progress"]``.

A score function has the signature ``score(obs, action, next_obs, data) -> float``: the
observation before the step, the action, the observation after it, and MuJoCo's ``MjData``
after the step (``data.qpos``, ``data.qvel``, ``data.xpos`` …; read it, never write it). A
user's own is loaded with :func:`load_behaviour_fn` from ``path/to/file.py:name`` or
``package.module:name``; the name may also hold a whole :class:`Behaviour`, to choose the
env's settings, the task text and the success measure as the named ones do.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import math
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from gapref.errors import ConfigError
from gapref.presets import ENV_PRESETS

ScoreFn = Callable[[np.ndarray, np.ndarray, np.ndarray, Any], float]
"""``score(obs, action, next_obs, data) -> float``; ``data`` is MuJoCo's MjData after the step."""

_NO_SETTINGS: Mapping[str, Any] = MappingProxyType({})


class BehaviourError(ConfigError):
    """A behaviour that cannot be loaded, or a score that is not a finite number."""


@dataclass(frozen=True)
class Behaviour:
    """A behaviour a person can teach, and the scripted score that stands in for them.

    ``progress`` gives each step's share of the success measure, summed over an episode
    (``measure`` names it: "flips per episode"); None: the episode's summed score is the
    measure.
    """

    name: str
    env: str
    """The Gymnasium env id it runs on."""
    score: ScoreFn
    task: str
    """The sentence the labeling page shows a person."""
    measure: str = "score per episode"
    progress: ScoreFn | None = None
    env_settings: Mapping[str, Any] = field(default_factory=lambda: _NO_SETTINGS)
    """Keyword arguments of ``gymnasium.make`` (a backflip must not end the episode when the
    torso tips over: ``terminate_when_unhealthy=False``)."""
    episode_steps: int | None = None
    """The episode's time limit in steps; None: the env's own (50 on Reacher, 1000 on Hopper)."""
    source: str = ""
    """Where the formula comes from, in a few words."""


# --------------------------------------------------------------------------------------
# The named behaviours. Planar robots: qpos = [x, z, pitch, joints...], qvel the same;
# a positive pitch rate tips the torso's top forward (toward +x).
# --------------------------------------------------------------------------------------

_HOPPER_DT = 0.008  # Hopper-v5's and Walker2d-v5's step: frame_skip 4 x 0.002 s
_CHEETAH_DT = 0.05  # HalfCheetah-v5's: frame_skip 5 x 0.01 s
_HOPPER_STAND_Z = 1.25  # the torso's height at reset
_FLIP_MIN_Z = 0.7  # below it the torso lies on the floor (the hopper's: ~0.2-0.4 m fallen)


def _pitch_rate(data: Any) -> float:
    return float(data.qvel[2])


def _up(data: Any) -> bool:
    """The torso is off the floor: a turn made lying down is a roll, not a flip."""
    return float(data.qpos[1]) > _FLIP_MIN_Z


def _spin_while_up(spin: float, data: Any) -> float:
    """A flip's score: ``spin`` (rad/s, the flip's direction positive) pays while the torso is
    up, and spin the other way costs wherever it is, so an episode's summed score is at most
    its net turn. Paying spin only while up and nothing down (the backflip's first form) paid a
    hopper that rocked back standing and forward lying 5.5 "backflips" an episode for half a
    turn (docs/behaviours.md)."""
    return spin if _up(data) else min(0.0, spin)


def _backflip(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    return _spin_while_up(-_pitch_rate(data), data)


def _forward_flips(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    # The torso's net forward turn, wherever it is: summed over an episode, whole turns. (A
    # count of the turns the score pays would count rocking as flips.)
    return _pitch_rate(data) * _HOPPER_DT / (2 * math.pi)


def _backflips(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    return -_forward_flips(obs, action, next_obs, data)


def _airborne_near_start(data: Any) -> bool:
    return float(data.qpos[1]) > _HOPPER_STAND_Z + 0.1 and abs(float(data.qpos[0])) < 0.5


def _jump_in_place(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    height = max(0.0, float(data.qpos[1]) - _HOPPER_STAND_Z)
    drift = min(abs(float(data.qvel[0])), 2.0)
    return 1.0 + 10.0 * height - 0.5 * drift


def _airborne_seconds(
    obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any
) -> float:
    return _HOPPER_DT if _airborne_near_start(data) else 0.0


def _run_backward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    return -float(data.qvel[0]) - 0.1 * float(np.sum(np.square(action)))


def _metres_backward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    return -float(data.qvel[0]) * _CHEETAH_DT


def _walker_flip(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    # The backflip's form, forward. URLB's standing x spin forms were tried first and dropped:
    # with spin counted forward only, the ceiling rocked the torso for no turn at all; with
    # backward spin counted, it fell forward once and lay there on most seeds
    # (docs/behaviours.md, benchmarks/flip_scores.py).
    return _spin_while_up(_pitch_rate(data), data)


_NO_FALLING = MappingProxyType({"terminate_when_unhealthy": False})

BEHAVIOURS: dict[str, Behaviour] = {
    b.name: b
    for b in (
        Behaviour(
            "hopper-backflip",
            "Hopper-v5",
            _backflip,
            task="do backflips: rotate backward (top of the body to the left), again and again",
            measure="backflips per episode",
            progress=_backflips,
            env_settings=_NO_FALLING,
            source="the torso's backward pitch rate (rad/s) while its centre is above 0.7 m "
            "(forward spin costs anywhere), the task of Christiano et al. 2017",
        ),
        Behaviour(
            "hopper-jump-in-place",
            "Hopper-v5",
            _jump_in_place,
            task="stand up and jump as high as possible without moving forward or backward",
            measure="seconds airborne within 0.5 m of the start",
            progress=_airborne_seconds,
            source="1 + 10 x the torso's height above standing - 0.5 x |forward speed| "
            "(capped at 2 m/s): the paper's first novel behaviour",
        ),
        Behaviour(
            "cheetah-run-backward",
            "HalfCheetah-v5",
            _run_backward,
            task="run backward (to the left) as fast as possible",
            measure="metres backward per episode",
            progress=_metres_backward,
            source="HalfCheetah-v5's reward with the forward speed's sign turned",
        ),
        Behaviour(
            "walker-flip",
            "Walker2d-v5",
            _walker_flip,
            task="do forward flips: rotate forward (top of the body to the right), again and again",
            measure="forward flips per episode",
            progress=_forward_flips,
            env_settings=_NO_FALLING,
            source="the torso's forward pitch rate (rad/s) while its centre is above 0.7 m "
            "(backward spin costs anywhere): the backflip's score, forward, on URLB's walker "
            "flip task (Laskin et al. 2021)",
        ),
    )
}


def finite_score(behaviour: Behaviour, value: object) -> float:
    """``value`` as a float; BehaviourError unless it is a finite real number."""
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise BehaviourError(
            f"behaviour {behaviour.name!r} scored a step {value!r} ({type(value).__name__}); "
            f"a score must be a finite float."
        ) from None
    if not math.isfinite(number):
        raise BehaviourError(
            f"behaviour {behaviour.name!r} scored a step {number}; a score must be a finite float."
        )
    return number


# --------------------------------------------------------------------------------------
# Choosing one: a name, or a user's function
# --------------------------------------------------------------------------------------


def named(name: str) -> Behaviour:
    """The named behaviour; ConfigError naming the accepted ones."""
    if name not in BEHAVIOURS:
        raise ConfigError(
            f"--behaviour {name!r} is unknown; accepted: {', '.join(sorted(BEHAVIOURS))}."
        )
    return BEHAVIOURS[name]


def _import_target(spec: str) -> Any:
    where, _, attr = spec.rpartition(":")
    flag = f"--behaviour-fn {spec!r}"
    if not where or not attr:
        raise BehaviourError(f"{flag} is not accepted; give path/to/file.py:NAME or module:NAME.")
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise BehaviourError(f"{flag}: {path} is not a file.")
        module_name = f"gapref_behaviour_{abs(hash(str(path.resolve())))}"
        loader_spec = importlib.util.spec_from_file_location(module_name, path)
        assert loader_spec is not None and loader_spec.loader is not None
        module = importlib.util.module_from_spec(loader_spec)
        sys.modules[module_name] = module
        try:
            loader_spec.loader.exec_module(module)
        except Exception as err:
            del sys.modules[module_name]
            raise BehaviourError(
                f"{flag}: {path} fails to import ({type(err).__name__}: {err})."
            ) from None
    else:
        try:
            module = importlib.import_module(where)
        except Exception as err:
            raise BehaviourError(
                f"{flag}: module {where!r} fails to import ({type(err).__name__}: {err})."
            ) from None
    if not hasattr(module, attr):
        raise BehaviourError(f"{flag}: {where} has no {attr!r}.")
    return getattr(module, attr)


def _check_signature(flag: str, fn: Any) -> None:
    if not callable(fn):
        raise BehaviourError(
            f"{flag} is a {type(fn).__name__}, not a function score(obs, action, next_obs, data) "
            f"or a gapref.behaviours.Behaviour."
        )
    try:
        inspect.signature(fn).bind(None, None, None, None)
    except TypeError:
        raise BehaviourError(
            f"{flag}: {getattr(fn, '__name__', fn)}{inspect.signature(fn)} does not take the four "
            f"arguments (obs, action, next_obs, data)."
        ) from None
    except ValueError:
        pass  # no signature to read (a builtin): the first step's call tells


def load_behaviour_fn(spec: str, env: str, task: str | None = None) -> Behaviour:
    """The user's behaviour at ``spec`` (``file.py:name`` or ``module:name``): a
    :class:`Behaviour`, or a score function run on ``env``.

    Raises:
        BehaviourError: one sentence, for a bad path, a missing name, a wrong signature.
    """
    flag = f"--behaviour-fn {spec!r}"
    target = _import_target(spec)
    if isinstance(target, Behaviour):
        _check_signature(flag, target.score)
        return target
    _check_signature(flag, target)
    name = getattr(target, "__name__", spec.rpartition(":")[2])
    return Behaviour(
        name=name,
        env=env,
        score=target,
        task=task or f"do what {name} scores highly on {env}",
        source=spec,
    )


def resolve(
    behaviour: str | None, behaviour_fn: str | None, env: str, task: str | None = None
) -> Behaviour | None:
    """The behaviour a run's settings name (None: the env's own reward)."""
    if behaviour and behaviour_fn:
        raise ConfigError("give --behaviour or --behaviour-fn, not both.")
    if behaviour:
        return named(behaviour)
    if behaviour_fn:
        return load_behaviour_fn(behaviour_fn, env, task)
    return None


def task_sentence(
    task: str | None, behaviour: str | None, behaviour_fn: str | None, env: str
) -> str:
    """The task sentence shown to a person: ``task`` (--task), else the behaviour's, else the
    env preset's; ConfigError, one sentence, for a behaviour that cannot be loaded."""
    if task:
        return task
    found = resolve(behaviour, behaviour_fn, env, task)
    if found is not None:
        return found.task
    preset = ENV_PRESETS.get(env)
    return preset.task if preset else f"do well at {env}"
