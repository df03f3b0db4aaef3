"""SAC's losses, as module-level pure functions a test can call alone.

Each loss takes the parameters it trains first and differentiates with respect to them only:
the critic losses move the critics, the actor losses the actor, the temperature loss log α.
"""

from __future__ import annotations

from typing import cast

import jax
import jax.numpy as jnp

from gapref.rl.buffers import Batch, PreferenceBatch
from gapref.rl.nets import Metrics, Params
from gapref.rl.policy import action_log_prob, sample_action
from gapref.rl.spec import SACSpec


def q_values(spec: SACSpec, critic_params: Params, obs: jax.Array, act: jax.Array) -> jax.Array:
    """Every critic's Q(obs, act): ``[N_CRITICS, B]``.

    CrossQ's critics read their running statistics here: ``critic_params`` must then hold
    the ``batch_stats`` collection beside ``params`` (``state.critic_params |
    state.critic_stats``)."""
    x = jnp.concatenate([obs, act], -1)
    if spec.config.crossq:
        q = cast(jax.Array, spec.critic.apply(critic_params, x, train=False))
    else:
        q = cast(jax.Array, spec.critic.apply(critic_params, x))
    return q[..., 0]


def critic_loss(
    critic_params: Params,
    target_critic_params: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Batch,
    key: jax.Array,
    spec: SACSpec,
) -> tuple[jax.Array, Metrics]:
    """Soft Bellman residual of every critic against the clipped double-Q target.

    target = r + gamma ((1 - terminal) (min_i Qtarget_i(s', a') - alpha log pi(a'|s'))
    + terminal V_abs), a' ~ pi(s'); loss = sum_i mean_B (Q_i(s, a) - target)^2. Only
    ``critic_params`` get a gradient: the target is a constant.

    V_abs = absorbing_reward / (1 - gamma) is the value of staying in the absorbing state for
    ever (Kostrikov et al. 2019, DAC), in closed form: the policy has no choice there, so no
    entropy term. With a zero absorbing reward (the true reward) it is the usual 0.
    """
    next_act, next_log_prob = sample_action(spec, actor_params, batch.next_obs, key)
    next_q = q_values(spec, target_critic_params, batch.next_obs, next_act).min(0)
    alpha = jnp.exp(log_alpha)
    gamma = spec.config.gamma
    absorbing_value = batch.absorbing_reward / (1.0 - gamma) if gamma < 1.0 else 0.0
    target = batch.reward + gamma * (
        (1.0 - batch.terminal) * (next_q - alpha * next_log_prob) + batch.terminal * absorbing_value
    )
    target = jax.lax.stop_gradient(target)
    q = q_values(spec, critic_params, batch.obs, batch.act)  # [N_CRITICS, B]
    loss = jnp.square(q - target).mean(-1).sum()
    return loss, {"critic_loss": loss, "q_mean": q.mean(), "reward_mean": batch.reward.mean()}


def crossq_critic_loss(
    critic_params: Params,
    critic_stats: Params,
    actor_params: Params,
    log_alpha: jax.Array,
    batch: Batch,
    key: jax.Array,
    spec: SACSpec,
) -> tuple[jax.Array, tuple[Metrics, Params]]:
    """CrossQ's Bellman residual: :func:`critic_loss` without target networks.

    (s, a) and (s', a') rows, a' ~ pi(s'), pass through the critics as one batch in training
    mode, so batch renormalisation normalises both with the same statistics; the (s', a')
    half's min over critics makes the target, held constant. Returns the loss and (metrics,
    the critics' updated ``batch_stats``).
    """
    # a' is data here: it enters the batch statistics that the (s, a) rows are normalised by,
    # and no gradient may reach the actor through them.
    next_act, next_log_prob = jax.lax.stop_gradient(
        sample_action(spec, actor_params, batch.next_obs, key)
    )
    rows = jnp.concatenate(
        [
            jnp.concatenate([batch.obs, batch.act], -1),
            jnp.concatenate([batch.next_obs, next_act], -1),
        ]
    )
    q_all, stats = spec.critic.apply(
        critic_params | critic_stats, rows, train=True, mutable=["batch_stats"]
    )
    q, q_next = jnp.split(q_all[..., 0], 2, axis=1)  # [N_CRITICS, B] each
    alpha = jnp.exp(log_alpha)
    gamma = spec.config.gamma
    absorbing_value = batch.absorbing_reward / (1.0 - gamma) if gamma < 1.0 else 0.0
    target = batch.reward + gamma * (
        (1.0 - batch.terminal) * (q_next.min(0) - alpha * next_log_prob)
        + batch.terminal * absorbing_value
    )
    target = jax.lax.stop_gradient(target)
    loss = jnp.square(q - target).mean(-1).sum()
    metrics = {"critic_loss": loss, "q_mean": q.mean(), "reward_mean": batch.reward.mean()}
    return loss, (metrics, stats)


def actor_loss(
    actor_params: Params,
    critic_params: Params,
    log_alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    spec: SACSpec,
) -> tuple[jax.Array, Metrics]:
    """E[alpha log pi(a|s) - min_i Q_i(s, a)], a ~ pi(s), over obs ``[B, O]``.

    Gradients reach ``actor_params`` only: the critics and alpha are constants here, but dQ/da
    flows through the action. ``metrics["entropy"]`` (-mean log pi) feeds :func:`alpha_loss`.
    """
    critic_params = jax.lax.stop_gradient(critic_params)
    alpha = jnp.exp(jax.lax.stop_gradient(log_alpha))
    act, log_prob = sample_action(spec, actor_params, obs, key)
    q = q_values(spec, critic_params, obs, act).min(0)
    loss = (alpha * log_prob - q).mean()
    return loss, {"actor_loss": loss, "entropy": jax.lax.stop_gradient(-log_prob.mean())}


def preference_actor_loss(
    actor_params: Params,
    critic_params: Params,
    log_alpha: jax.Array,
    pref: PreferenceBatch,
    key: jax.Array,
    spec: SACSpec,
) -> tuple[jax.Array, Metrics]:
    """Our reading of the paper's eq. 8 as an extra actor loss (docs/method.md).

    Toward D_p: the soft value of the policy's own actions on states of preferred segments,
    E[alpha log pi(a~|s) - min_i Q_i(s, a~)]. Away from D_np: the likelihood of the actions
    taken in non-preferred segments, E[max(log pi(a|s), floor)]; the floor
    (``log_prob_floor_per_dim`` x |A|) stops the push once an action is unlikely enough, since
    a log-density can be driven down without bound.

    Taken literally, eq. 8 has no gradient toward r^ (r^ does not depend on theta) and its D_np
    term -log(exp(r^ME)/pi) = log pi - r^ME *raises* the likelihood of non-preferred actions;
    both terms here have the sign of the paper's stated intent. Gradients reach
    ``actor_params`` only.
    """
    toward, _ = actor_loss(actor_params, critic_params, log_alpha, pref.preferred_obs, key, spec)
    log_prob = action_log_prob(spec, actor_params, pref.nonpreferred_obs, pref.nonpreferred_act)
    away = jnp.maximum(log_prob, spec.log_prob_floor).mean()
    return toward + away, {"pref_toward": toward, "pref_away_log_prob": away}


def alpha_loss(
    log_alpha: jax.Array, entropy: jax.Array, target_entropy: float
) -> tuple[jax.Array, Metrics]:
    """Temperature loss log_alpha (H - H_target): raises alpha while entropy H is too low.

    Equal to the torch learner's -mean(log_alpha (log pi + H_target)), with H = -mean log pi
    measured by :func:`actor_loss` (a constant here).
    """
    loss = log_alpha * (jax.lax.stop_gradient(entropy) - target_entropy)
    return loss, {"alpha_loss": loss, "alpha": jnp.exp(log_alpha)}
