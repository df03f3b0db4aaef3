"""Soft actor-critic (Haarnoja et al. 2018) with twin critics and automatic temperature.

The maths stands in three module-level losses that a test can call alone; ``SAC.update``
composes them. Speed comes from doing few calls, not less arithmetic: the twin critics are one
batched module (:class:`~gapref.nets.EnsembleMLP`), the three losses share one backward pass
and one fused Adam step, target networks move with one ``_foreach_lerp_``, and nothing leaves
the tensor world (no ``.item()``) inside an update.

Sharing one backward pass means the actor is trained against the critics of the start of the
step rather than the just-updated ones (as in several JAX implementations); with one gradient
step per env step and Polyak-averaged targets the difference is below the noise.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from gapref.nets import EnsembleMLP, mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
_LOG2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


@dataclass(frozen=True)
class SACConfig:
    """SAC's hyperparameters (defaults: the paper's learning rate and discount)."""

    actor_hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the actor (the paper: two layers of 64)."""
    critic_hidden: tuple[int, ...] = (64,)
    """Hidden layer sizes of each critic (the paper: one layer of 64)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak step of the target critics."""
    lr: float = 3e-4
    """Adam learning rate of actor, critics and temperature."""
    batch_size: int = 256
    """Transitions per gradient step."""
    init_alpha: float = 1.0
    """Initial entropy temperature (then tuned to the target entropy -|A|)."""
    preference_weight: float = 0.5
    """Weight of the preference-shaped actor term (eq. 8) when it is switched on."""
    log_prob_floor_per_dim: float = -3.0
    """Eq. 8's push away from non-preferred actions stops below this log-density per dim."""


@dataclass(frozen=True)
class Batch:
    """A minibatch of transitions: obs/next_obs ``[B, O]``, act ``[B, A]``, reward/done ``[B]``."""

    obs: torch.Tensor
    act: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    next_obs: torch.Tensor


@dataclass(frozen=True)
class PreferenceBatch:
    """States of labeled segments for the preference-shaped actor term (paper eq. 8).

    preferred_obs ``[B, O]``: states of preferred segments; nonpreferred_obs ``[B, O]`` and
    nonpreferred_act ``[B, A]``: states and the actions taken in non-preferred segments.
    """

    preferred_obs: torch.Tensor
    nonpreferred_obs: torch.Tensor
    nonpreferred_act: torch.Tensor


class Actor(nn.Module):
    """Tanh-squashed diagonal Gaussian policy, rescaled to the action box."""

    scale: torch.Tensor
    bias: torch.Tensor

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], low: np.ndarray, high: np.ndarray
    ) -> None:
        super().__init__()
        self.trunk = mlp(obs_dim, hidden, 2 * act_dim)
        self.register_buffer("scale", torch.as_tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("bias", torch.as_tensor((high + low) / 2.0, dtype=torch.float32))
        self.log_scale_sum = float(np.log((high - low) / 2.0).sum())

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std of the pre-tanh Gaussian, each ``[B, A]``."""
        mean, log_std = self.trunk(obs).chunk(2, dim=-1)
        # Soft clamp (as CleanRL): keeps gradients alive at the bounds.
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1.0)
        return mean, log_std

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action ``[B, A]`` in the env's box and its log-density ``[B]``."""
        mean, log_std = self(obs)
        eps = torch.randn_like(mean)
        u = mean + log_std.exp() * eps
        # log N(u) - log|d tanh(u)/du|, with log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)).
        log_prob = (
            -0.5 * eps.square() - log_std - 2.0 * (_LOG2 - u - nn.functional.softplus(-2.0 * u))
        ).sum(-1) - (_HALF_LOG_2PI * mean.shape[-1] + self.log_scale_sum)
        return torch.tanh(u) * self.scale + self.bias, log_prob

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log π(act | obs) ``[B]`` of given actions in the env's box (clipped off its edges)."""
        mean, log_std = self(obs)
        y = ((act - self.bias) / self.scale).clamp(-1.0 + 1e-4, 1.0 - 1e-4)
        u = torch.atanh(y)
        z = (u - mean) / log_std.exp()
        return (
            -0.5 * z.square() - log_std - 2.0 * (_LOG2 - u - nn.functional.softplus(-2.0 * u))
        ).sum(-1) - (_HALF_LOG_2PI * mean.shape[-1] + self.log_scale_sum)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        mean, _ = self(obs)
        return torch.tanh(mean) * self.scale + self.bias


def critic_loss(
    critic: EnsembleMLP,
    target_critic: EnsembleMLP,
    actor: Actor,
    batch: Batch,
    alpha: torch.Tensor,
    gamma: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Soft Bellman residual of every critic against the clipped double-Q target."""
    with torch.no_grad():
        next_act, next_log_prob = actor.sample(batch.next_obs)
        next_q = target_critic(torch.cat([batch.next_obs, next_act], -1)).amin(0).squeeze(-1)
        target = batch.reward + gamma * (1.0 - batch.done) * (next_q - alpha * next_log_prob)
    q = critic(torch.cat([batch.obs, batch.act], -1)).squeeze(-1)  # [n_critics, B]
    loss = (q - target).square().mean(-1).sum()
    return loss, {"critic_loss": loss.detach(), "q_mean": q.detach().mean()}


def actor_loss(
    actor: Actor, critic: EnsembleMLP, obs: torch.Tensor, alpha: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """E[alpha log pi(a|s) - min_i Q_i(s, a)], a ~ pi; also returns log pi ``[B]``.

    The critics are evaluated with detached parameters: this loss trains the actor only.
    """
    act, log_prob = actor.sample(obs)
    q = critic.detached_forward(torch.cat([obs, act], -1)).amin(0).squeeze(-1)
    loss = (alpha * log_prob - q).mean()
    return loss, log_prob, {"actor_loss": loss.detach(), "entropy": -log_prob.detach().mean()}


def preference_actor_loss(
    actor: Actor,
    critic: EnsembleMLP,
    pref: PreferenceBatch,
    alpha: torch.Tensor,
    log_prob_floor: float,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Our reading of the paper's eq. 8 as an extra actor loss (docs/method.md).

    Toward D_p: the soft value of the policy's own actions on states of preferred segments,
    E[α log π(ã|s) − min_i Q_i(s, ã)]. Away from D_np: the likelihood of the actions taken in
    non-preferred segments, E[max(log π(a|s), floor)]; the floor stops the push once an action
    is unlikely enough, since a log-density can be driven down without bound.

    Taken literally, eq. 8 has no gradient toward r̂ (r̂ does not depend on θ) and its D_np
    term −log(exp(r^ME)/π) = log π − r^ME *raises* the likelihood of non-preferred actions;
    both terms here have the sign of the paper's stated intent.
    """
    toward, _, _ = actor_loss(actor, critic, pref.preferred_obs, alpha)
    log_prob = actor.log_prob(pref.nonpreferred_obs, pref.nonpreferred_act)
    away = log_prob.clamp(min=log_prob_floor).mean()
    return toward + away, {"pref_toward": toward.detach(), "pref_away_log_prob": away.detach()}


def alpha_loss(
    log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Temperature loss: raise alpha while the policy's entropy is below the target."""
    loss = -(log_alpha * (log_prob.detach() + target_entropy)).mean()
    return loss, {"alpha_loss": loss.detach(), "alpha": log_alpha.detach().exp()}


class SAC:
    """The learner: actor, twin critics with targets, temperature, one optimiser."""

    def __init__(
        self,
        obs_dim: int,
        act_low: np.ndarray,
        act_high: np.ndarray,
        config: SACConfig,
        device: torch.device,
    ) -> None:
        act_dim = int(np.prod(act_low.shape))
        self.config = config
        self.device = device
        self.actor = Actor(obs_dim, act_dim, config.actor_hidden, act_low, act_high).to(device)
        self.critic = EnsembleMLP(2, obs_dim + act_dim, config.critic_hidden, 1).to(device)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(config.init_alpha), device=device, requires_grad=True
        )
        self.target_entropy = -float(act_dim)
        self.log_prob_floor = config.log_prob_floor_per_dim * act_dim
        self.optimizer = torch.optim.Adam(
            [*self.actor.parameters(), *self.critic.parameters(), self.log_alpha],
            lr=config.lr,
            fused=True,
        )
        self._critic_params: list[torch.Tensor] = list(self.critic.parameters())
        self._target_params: list[torch.Tensor] = list(self.target_critic.parameters())

    def update(
        self, batch: Batch, preference: PreferenceBatch | None = None
    ) -> dict[str, torch.Tensor]:
        """One gradient step of critics, actor and temperature; metrics as 0-d tensors.

        With ``preference`` (``--actor-objective preference``) the actor also minimises
        ``preference_weight`` x :func:`preference_actor_loss` (eq. 8).
        """
        alpha = self.log_alpha.detach().exp()
        loss_q, metrics = critic_loss(
            self.critic, self.target_critic, self.actor, batch, alpha, self.config.gamma
        )
        loss_pi, log_prob, actor_metrics = actor_loss(self.actor, self.critic, batch.obs, alpha)
        loss_alpha, alpha_metrics = alpha_loss(self.log_alpha, log_prob, self.target_entropy)
        loss = loss_q + loss_pi + loss_alpha
        if preference is not None:
            loss_pref, pref_metrics = preference_actor_loss(
                self.actor, self.critic, preference, alpha, self.log_prob_floor
            )
            loss = loss + self.config.preference_weight * loss_pref
            metrics = metrics | pref_metrics

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._critic_params, self.config.tau)
        return metrics | actor_metrics | alpha_metrics

    @torch.no_grad()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions ``[N, A]`` for observations ``[N, O]``."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        act = self.actor.deterministic(obs_t) if deterministic else self.actor.sample(obs_t)[0]
        return act.cpu().numpy()

    def state_dict(self) -> dict[str, object]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.actor.load_state_dict(state["actor"])  # type: ignore[arg-type]
        self.critic.load_state_dict(state["critic"])  # type: ignore[arg-type]
        self.target_critic.load_state_dict(state["target_critic"])  # type: ignore[arg-type]
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])  # type: ignore[arg-type]
        self.optimizer.load_state_dict(state["optimizer"])  # type: ignore[arg-type]
