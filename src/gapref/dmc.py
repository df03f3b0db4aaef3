"""The DeepMind Control Suite through Shimmy's Gymnasium ids, ``dm_control/<domain>-<task>-v0``
(``dm_control/walker-walk-v0``, ``dm_control/cheetah-run-v0``): the benchmark on which
preference-based RL papers report (PEBBLE, SURF, QPA, PPE, in B-Pref's settings).

Shimmy's env observes a dict of named arrays; :func:`make` flattens it into one vector, in the
observation space's key order. Its episodes end by time after 1000 steps, each one control
step of the task (B-Pref: action repeat 1); gapref's 50-step segment is B-Pref's. MuJoCo's
model and data are those of the task's dm_control physics (:func:`model_and_data`), so that
the state capture, clips re-rendered from saved states and the evaluation read them as they
read a Gymnasium MuJoCo env's. Only the Control Suite's tasks are accepted: the ids of
dm_control's locomotion library (``dm_control/CmuHumanoidRunGaps-v0``, ...) observe images
and walls of their own, which gapref neither flattens nor renders.
"""

from __future__ import annotations

import re
from dataclasses import replace
from typing import Any

import gymnasium as gym
import mujoco

from gapref.errors import ConfigError

PREFIX = "dm_control/"
#: A Control Suite id: lower-case domain and task (``point_mass-easy``, ``walker-walk``).
SUITE_ID = re.compile(r"^dm_control/[a-z0-9_]+-[a-z0-9_]+-v0$")
EPISODE_STEPS = 1000
"""Control steps in a Control Suite episode (every task's time limit)."""
INSTALL = "pip install dm-control==1.0.52 shimmy==2.0.1"


def is_dmc(env_id: str) -> bool:
    """Whether ``env_id`` names a dm_control task (accepted or not)."""
    return env_id.startswith(PREFIX)


def register() -> None:
    """Register Shimmy's dm_control ids with Gymnasium (importing Shimmy does); ConfigError
    where dm-control or Shimmy is not installed."""
    try:
        import shimmy  # noqa: F401
        import shimmy.dm_control_compatibility  # noqa: F401
    except ImportError as err:
        raise ConfigError(
            f"the DeepMind Control Suite needs dm-control and Shimmy ({err}); install them "
            f"with {INSTALL}, or run the README's set-up."
        ) from None


def suite_ids() -> list[str]:
    """Every Control Suite id Shimmy registers, sorted."""
    register()
    return sorted(k for k in gym.envs.registry if SUITE_ID.match(k))


def check_id(env_id: str) -> gym.envs.registration.EnvSpec:
    """The spec of a Control Suite id, or a ConfigError (one sentence) naming what is accepted."""
    register()
    spec = gym.envs.registry.get(env_id)
    if spec is not None and SUITE_ID.match(env_id):
        return replace(spec, max_episode_steps=EPISODE_STEPS)  # as make() gives it
    why = "is not a DeepMind Control Suite task"
    if spec is not None:
        why = "is a task of dm_control's locomotion library, which gapref cannot flatten or render"
    raise ConfigError(
        f"--env {env_id!r} {why}; use one of the {len(suite_ids())} Control Suite ids, "
        f"dm_control/<domain>-<task>-v0, e.g. dm_control/walker-walk-v0 or "
        f"dm_control/cheetah-run-v0."
    )


def make(env_id: str, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """One Control Suite env copy, its observation flattened, its episodes 1000 steps."""
    register()
    kwargs.setdefault("max_episode_steps", EPISODE_STEPS)
    env = gym.make(env_id, render_mode=render_mode, **kwargs)
    return gym.wrappers.FlattenObservation(env)


def model_and_data(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData] | None:
    """MuJoCo's model and data of a dm_control env copy (None for any other env)."""
    physics = getattr(env.unwrapped, "physics", None)
    if physics is None:
        return None
    return physics.model.ptr, physics.data.ptr
