"""The walker flip's scores that were tried and not kept, as user behaviours, so that the
search in docs/behaviours.md reruns from today's tree:

    gapref reproduce --methods behaviour-reward --envs Walker2d-v5 --seeds 3 --steps 100000 \\
        --workers 1 --out results/walker-flip-product \\
        --extra eval_every=10000 eval_episodes=10 checkpoint_every=10000 \\
        behaviour_fn=benchmarks/flip_scores.py:product

Each is URLB's walker flip (Laskin et al. 2021) with the torso's pitch rate for its angular
momentum: ``one_sided`` as URLB writes it, ``additive`` and ``product`` with backward spin
counted. The flip gapref names (``walker-flip``) is the hopper backflip's form turned
forward. Every one's success measure is the torso's net forward turn.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from gapref.behaviours import BEHAVIOURS, Behaviour

SPIN = 5.0  # rad/s at which the spin term saturates (URLB's _SPIN_SPEED)


def _stand(data: Any) -> float:
    height, pitch = float(data.qpos[1]), float(data.qpos[2])
    standing = min(1.0, max(0.0, (height - 0.6) / 0.6))
    return (3.0 * standing + (1.0 + math.cos(pitch)) / 2.0) / 4.0


def _one_sided(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    spin = min(1.0, max(0.0, float(data.qvel[2]) / SPIN))
    return _stand(data) * (1.0 + 5.0 * spin) / 6.0


def _additive(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    return (_stand(data) + 5.0 * min(1.0, float(data.qvel[2]) / SPIN)) / 6.0


def _product(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    return _stand(data) * (1.0 + 5.0 * min(1.0, float(data.qvel[2]) / SPIN)) / 6.0


def _flip(name: str, score: Any) -> Behaviour:
    """The named walker flip (its env, settings, task and net-turn measure) with ``score``."""
    return replace(BEHAVIOURS["walker-flip"], name=f"walker-flip-{name}", score=score, source="")


one_sided = _flip("one-sided", _one_sided)
additive = _flip("additive", _additive)
product = _flip("product", _product)
