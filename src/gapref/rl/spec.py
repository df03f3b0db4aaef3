"""What the actor-critic is before it has any state: its config (:class:`SACConfig`, the
``--lr``, ``--actor-hidden`` ... flags) and :class:`SACSpec`, what jit treats as constant
(sizes, the action box, the config). Below the policy, the losses and the update, which all
read it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from gapref.checks import AT_LEAST_ZERO, POSITIVE, Range
from gapref.rl.nets import Actor, EnsembleMLP, EnsembleRenormMLP

PAPER_ACTOR_HIDDEN: tuple[int, ...] = (64, 64)
"""The paper's actor: two hidden layers of 64."""


PAPER_CRITIC_HIDDEN: tuple[int, ...] = (64,)
"""The paper's critics: one hidden layer of 64."""


N_CRITICS = 2


@dataclass(frozen=True)
class SACConfig:
    """The actor-critic (SAC, or CrossQ's critics with --learner crossq): its networks,
    optimiser and objective."""

    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor (CleanRL's, SB3's and Tianshou's; --nets paper: 64 64)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of each of the two critics (--nets paper: 64)."""
    gamma: float = 0.99
    """Discount factor (the paper's)."""
    tau: float = 0.005
    """Polyak step of the target critics (SAC; CrossQ has none)."""
    lr: float = 3e-4
    """Adam learning rate of the actor and the temperature, and of the critics unless
    --critic-lr is given (--learner sets it: sac 3e-4, the paper's; crossq 1e-3)."""
    critic_lr: float | None = None
    """Adam learning rate of the critics (None: --lr)."""
    batch_size: int = 256
    """Transitions per gradient step."""
    replay_recent_share: float = 0.0
    """QPA's hybrid experience replay (Hu et al. 2024): this share of each minibatch comes
    from the --replay-recent-rows newest transitions, the rest from the whole buffer, so the
    critics fit the states the policy reaches now, where the newest labels are. 0: uniform."""
    replay_recent_rows: int = 10_000
    """How many of the newest transitions --replay-recent-share draws from."""
    init_alpha: float = 1.0
    """Entropy temperature at the start."""
    autotune_alpha: bool = True
    """Tune the temperature toward the target entropy -|A| (--no-autotune-alpha holds it at
    --init-alpha)."""
    crossq: Annotated[bool, tyro.conf.Suppress] = False
    """CrossQ's critics (Bhatt et al. 2024; set by --learner crossq): batch renormalisation in
    every critic layer, no target networks, and (s, a) and (s', a') rows in one joint batch so
    that both share its statistics; the target is that forward pass's (s', a') half, held
    constant."""
    renorm_warmup: int = 10_000
    """CrossQ: training calls of a batch-renorm layer (one a gradient step) before it corrects
    toward its running statistics; plain batch normalisation until then. The actor follows
    the critics' running-statistics output, which equals what they are fitted in only once
    warm: SBX's 100,000 kept a 100k-step run's critics cold throughout, and its deterministic
    evaluations swung and fell (docs/experiments/learner.md)."""
    policy_delay: int = 1
    """Gradient steps of the critics per step of the actor and the temperature (--learner
    sets it: sac 1, crossq 3)."""
    adam_b1: float = 0.9
    """Adam's first-moment decay for the actor and the critics (--learner sets it: sac 0.9,
    crossq 0.5)."""
    actor_objective: str = "sac"
    """sac, or preference: the actor also follows the paper's eq. 8 term on labeled pairs
    (the GAN-assisted methods' default)."""
    preference_weight: float = 0.5
    """Weight of the eq. 8 actor term when --actor-objective preference."""
    log_prob_floor_per_dim: float = -3.0
    """Eq. 8's push away from non-preferred actions stops below this log-density per action
    dimension."""

    RANGES: ClassVar[dict[str, Range]] = {
        "gamma": Range(0.0, 1.0, low_in=False),
        "tau": Range(0.0, 1.0, low_in=False),
        "adam_b1": Range(0.0, 1.0, high_in=False),
        "lr": POSITIVE,
        "critic_lr": POSITIVE,
        "init_alpha": POSITIVE,
        "preference_weight": AT_LEAST_ZERO,
        "batch_size": POSITIVE,
        "replay_recent_share": Range(0.0, 1.0),
        "replay_recent_rows": POSITIVE,
        "policy_delay": POSITIVE,
        "renorm_warmup": POSITIVE,
        "log_prob_floor_per_dim": Range(),
    }
    """What each number accepts (gapref.checks)."""


def paper_config(**overrides: Any) -> SACConfig:
    """The paper's network sizes (actor 64 64, critics 64), other fields as given or default."""
    sizes: dict[str, Any] = {
        "actor_hidden": PAPER_ACTOR_HIDDEN,
        "critic_hidden": PAPER_CRITIC_HIDDEN,
    }
    return SACConfig(**(sizes | overrides))


@dataclass(frozen=True)
class SACSpec:
    """What jit treats as a constant: sizes, the action box and the config (hashable)."""

    obs_dim: int
    act_low: tuple[float, ...]
    act_high: tuple[float, ...]
    config: SACConfig

    @classmethod
    def from_box(
        cls, obs_dim: int, act_low: np.ndarray, act_high: np.ndarray, config: SACConfig
    ) -> SACSpec:
        """A spec for a flat ``Box`` action space with bounds ``act_low``/``act_high`` ``[A]``."""
        low, high = np.asarray(act_low, float).reshape(-1), np.asarray(act_high, float).reshape(-1)
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
            raise ValueError(
                f"SAC squashes actions into a bounded box; this action space's bounds "
                f"low={low.tolist()} high={high.tolist()} are not finite with high > low"
            )
        return cls(obs_dim, tuple(low.tolist()), tuple(high.tolist()), config)

    @property
    def act_dim(self) -> int:
        return len(self.act_low)

    @property
    def actor(self) -> Actor:
        return Actor(tuple(self.config.actor_hidden), self.act_dim)

    @property
    def critic(self) -> EnsembleMLP | EnsembleRenormMLP:
        hidden = tuple(self.config.critic_hidden)
        if self.config.crossq:
            return EnsembleRenormMLP(N_CRITICS, hidden, 1, self.config.renorm_warmup)
        return EnsembleMLP(N_CRITICS, hidden, 1)

    @property
    def target_entropy(self) -> float:
        return -float(self.act_dim)

    @property
    def log_prob_floor(self) -> float:
        return self.config.log_prob_floor_per_dim * self.act_dim

    def box(self) -> tuple[jax.Array, jax.Array, float]:
        """Scale ``[A]``, centre ``[A]`` and sum of log-scales of the action box."""
        low, high = np.asarray(self.act_low), np.asarray(self.act_high)
        scale = (high - low) / 2.0
        return (
            jnp.asarray(scale, jnp.float32),
            jnp.asarray((high + low) / 2.0, jnp.float32),
            float(np.log(scale).sum()),
        )
