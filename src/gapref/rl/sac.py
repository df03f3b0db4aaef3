"""Soft actor-critic (Haarnoja et al. 2018) in JAX: its config, its state and one update.

The learner's parts, one home each: the policy's distribution (:mod:`gapref.rl.policy`),
the losses as module-level pure functions a test can call alone
(:mod:`gapref.rl.losses`), the device-held data, replay buffer included
(:mod:`gapref.rl.buffers`), PEBBLE's intrinsic reward (:mod:`gapref.rl.exploration`), and
the jitted calls over many steps with the :class:`~gapref.rl.agent.SAC` wrapper
(:mod:`gapref.rl.agent`). Here: :class:`SACConfig`, :class:`SACSpec` (what jit treats as
constant), :class:`SACState` and :func:`update`, which composes the losses into one
gradient step. ``crossq=True`` swaps the critics for CrossQ's (Bhatt et al. 2024).

Order of one step (as CleanRL and SBX): critic step, then the actor step against the
just-updated critics, then the temperature step on the entropy the actor step measured, then
the Polyak update of the target critics. (The torch learner shares one backward pass across
the three instead, i.e. its actor sees the critics of the start of the step.)

The updating functions donate the state: an argument passed in is invalid afterwards; keep
the returned one.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import optax
from flax import struct

from gapref.rl.buffers import Batch, PreferenceBatch
from gapref.rl.losses import (
    actor_loss,
    alpha_loss,
    critic_loss,
    crossq_critic_loss,
    preference_actor_loss,
)
from gapref.rl.nets import Metrics, Params

# SACConfig too: checkpoints written before rl/spec.py existed pickle it as this module's.
from gapref.rl.spec import SACConfig, SACSpec  # noqa: F401


class SACState(struct.PyTreeNode):
    """Everything an update changes; ``spec`` rides along as static (non-array) data."""

    actor_params: Params
    critic_params: Params
    target_critic_params: Params
    """The critics' Polyak average (CrossQ has none: kept at the initial critics, unused)."""
    critic_stats: Params
    """CrossQ: the critics' running batch statistics (``{"batch_stats": ...}``); SAC: ``{}``."""
    log_alpha: jax.Array
    """0-d float32."""
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    alpha_opt_state: optax.OptState
    step: jax.Array
    """0-d int32: gradient steps taken."""
    spec: SACSpec = struct.field(pytree_node=False)


def _adam(spec: SACSpec) -> optax.GradientTransformation:
    return optax.adam(spec.config.lr, b1=spec.config.adam_b1)


def _critic_adam(spec: SACSpec) -> optax.GradientTransformation:
    # Adam's state does not depend on its learning rate: a checkpoint loads under either.
    lr = spec.config.critic_lr
    return optax.adam(spec.config.lr if lr is None else lr, b1=spec.config.adam_b1)


def _alpha_adam(spec: SACSpec) -> optax.GradientTransformation:
    return optax.adam(spec.config.lr)


@partial(jax.jit, static_argnums=(0,))
def init_state(spec: SACSpec, key: jax.Array) -> SACState:
    """Fresh networks (target critics = critics), alpha = ``init_alpha``, Adam moments zero.

    Jitted: run eagerly, flax's initialisers would compile one small program per operation.
    """
    actor_key, critic_key = jax.random.split(key)
    obs = jnp.zeros((1, spec.obs_dim), jnp.float32)
    actor_params = spec.actor.init(actor_key, obs)
    variables = spec.critic.init(
        critic_key, jnp.zeros((1, spec.obs_dim + spec.act_dim), jnp.float32)
    )
    critic_params = {"params": variables["params"]}
    critic_stats = {"batch_stats": variables["batch_stats"]} if "batch_stats" in variables else {}
    log_alpha = jnp.asarray(math.log(spec.config.init_alpha), jnp.float32)
    adam = _adam(spec)
    return SACState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=jax.tree.map(jnp.copy, critic_params),
        critic_stats=critic_stats,
        log_alpha=log_alpha,
        actor_opt_state=adam.init(actor_params),
        critic_opt_state=_critic_adam(spec).init(critic_params),
        alpha_opt_state=_alpha_adam(spec).init(log_alpha),
        step=jnp.zeros((), jnp.int32),
        spec=spec,
    )


def _update_parts(
    state: SACState, batch: Batch, key: jax.Array, pref: PreferenceBatch | None = None
) -> tuple[SACState, Metrics, Metrics]:
    """One update; the critics' metrics and the actor's (zeros on a step the actor skips,
    see ``policy_delay``) come back apart."""
    spec = state.spec
    critic_key, actor_key, pref_key = jax.random.split(key, 3)

    # Critics: one step on the soft Bellman residual.
    critic_stats = state.critic_stats
    if spec.config.crossq:
        grads, (metrics, critic_stats) = jax.grad(crossq_critic_loss, has_aux=True)(
            state.critic_params,
            state.critic_stats,
            state.actor_params,
            state.log_alpha,
            batch,
            critic_key,
            spec,
        )
    else:
        grads, metrics = jax.grad(critic_loss, has_aux=True)(
            state.critic_params,
            state.target_critic_params,
            state.actor_params,
            state.log_alpha,
            batch,
            critic_key,
            spec,
        )
    updates, critic_opt_state = _critic_adam(spec).update(
        grads, state.critic_opt_state, state.critic_params
    )
    critic_params = optax.apply_updates(state.critic_params, updates)
    critics = critic_params | critic_stats  # what the actor reads (CrossQ: running stats)

    # Actor: against the just-updated critics, plus the eq. 8 term when labels are given.
    def total_actor_loss(actor_params: Params) -> tuple[jax.Array, Metrics]:
        loss, m = actor_loss(actor_params, critics, state.log_alpha, batch.obs, actor_key, spec)
        if pref is not None:
            pref_loss, pref_m = preference_actor_loss(
                actor_params, critics, state.log_alpha, pref, pref_key, spec
            )
            # Off (active 0) before the first decided label: one compilation serves the run.
            loss = loss + spec.config.preference_weight * pref.active * pref_loss
            m = m | {k: v * pref.active for k, v in pref_m.items()}
        return loss, m

    def actor_step(_: None) -> tuple[Params, optax.OptState, jax.Array, optax.OptState, Metrics]:
        grads, actor_metrics = jax.grad(total_actor_loss, has_aux=True)(state.actor_params)
        updates, actor_opt_state = _adam(spec).update(
            grads, state.actor_opt_state, state.actor_params
        )
        actor_params = optax.apply_updates(state.actor_params, updates)
        # Temperature: toward the target entropy -|A|, on the entropy the actor step measured
        # (held at init_alpha when it is not tuned).
        grad, alpha_metrics = jax.grad(alpha_loss, has_aux=True)(
            state.log_alpha, actor_metrics["entropy"], spec.target_entropy
        )
        log_alpha, alpha_opt_state = state.log_alpha, state.alpha_opt_state
        if spec.config.autotune_alpha:
            updates, alpha_opt_state = _alpha_adam(spec).update(grad, alpha_opt_state, log_alpha)
            log_alpha = optax.apply_updates(log_alpha, updates)
        out_metrics = actor_metrics | alpha_metrics | {"actor_updates": jnp.ones((), jnp.float32)}
        return actor_params, actor_opt_state, log_alpha, alpha_opt_state, out_metrics

    if spec.config.policy_delay == 1:
        actor = actor_step(None)
    else:

        def skip(_: None) -> tuple[Params, optax.OptState, jax.Array, optax.OptState, Metrics]:
            shapes = jax.eval_shape(actor_step, None)[4]
            zeros = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)
            return (
                state.actor_params,
                state.actor_opt_state,
                state.log_alpha,
                state.alpha_opt_state,
                zeros,
            )

        due = state.step % spec.config.policy_delay == 0
        actor = jax.lax.cond(due, actor_step, skip, None)
    actor_params, actor_opt_state, log_alpha, alpha_opt_state, actor_metrics = actor

    target_critic_params = state.target_critic_params
    if not spec.config.crossq:
        target_critic_params = optax.incremental_update(
            critic_params, state.target_critic_params, spec.config.tau
        )
    new_state = state.replace(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=target_critic_params,
        critic_stats=critic_stats,
        log_alpha=log_alpha,
        actor_opt_state=actor_opt_state,
        critic_opt_state=critic_opt_state,
        alpha_opt_state=alpha_opt_state,
        step=state.step + 1,
    )
    return new_state, metrics, actor_metrics


def _update(
    state: SACState, batch: Batch, key: jax.Array, pref: PreferenceBatch | None = None
) -> tuple[SACState, Metrics]:
    state, critic_metrics, actor_metrics = _update_parts(state, batch, key, pref)
    return state, critic_metrics | actor_metrics


@partial(jax.jit, donate_argnums=(0,))
def update(
    state: SACState, batch: Batch, key: jax.Array, pref: PreferenceBatch | None = None
) -> tuple[SACState, Metrics]:
    """One gradient step of critics, actor and temperature, then the target critics' Polyak step.

    With ``pref`` the actor also minimises ``preference_weight`` x
    :func:`preference_actor_loss` (eq. 8). ``state`` is donated.
    """
    return _update(state, batch, key, pref)
