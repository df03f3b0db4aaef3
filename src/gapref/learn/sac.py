"""Soft actor-critic (Haarnoja et al. 2018) in JAX: twin critics, automatic temperature, eq. 8.

The maths is gapref 0.1's torch learner's, written as module-level pure losses
that a test can call alone; :func:`update` composes them into one gradient step. The replay
buffer lives on the device (:class:`Replay`), so :func:`update_many` can sample the minibatches
of the N gradient steps of one vector step and take those steps in one jitted call, and
:func:`add_update_act` goes one further: store the vector step, take its N updates and draw the
next actions, one dispatch and one device-to-host copy per env step. Small networks on a CPU
are bound by per-call overhead, which this removes; at 2x256 the update itself runs near the
CPU's matmul peak (benchmarks/jax_sac_throughput.py).

Order of one step (as CleanRL and SBX): critic step, then the actor step against the
just-updated critics, then the temperature step on the entropy the actor step measured, then
the Polyak update of the target critics. (The torch learner shares one backward pass across
the three instead, i.e. its actor sees the critics of the start of the step.)

The updating functions donate the state (and the replay buffer where they return one): an
argument passed in is invalid afterwards; keep the returned one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any, cast

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from gapref.learn.nets import MLP, EnsembleMLP, EnsembleRenormMLP

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
"""Soft bounds of the pre-tanh Gaussian's log-std (as CleanRL and the torch learner)."""
PAPER_ACTOR_HIDDEN: tuple[int, ...] = (64, 64)
"""The paper's actor: two hidden layers of 64."""
PAPER_CRITIC_HIDDEN: tuple[int, ...] = (64,)
"""The paper's critics: one hidden layer of 64."""
N_CRITICS = 2
_LOG2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)

Params = Any
"""A flax parameter pytree (``{"params": ...}``)."""
Metrics = dict[str, jax.Array]
"""Scalar (0-d) metrics of an update, still on the device: read them when logging only."""


@dataclass(frozen=True)
class SACConfig:
    """SAC's hyperparameters (defaults: CleanRL's, SB3's and Tianshou's network sizes)."""

    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the actor (the paper's: 64 64, see ``paper_config``)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of each of the two critics (the paper's: 64)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak step of the target critics."""
    lr: float = 3e-4
    """Adam learning rate of the actor and the temperature (and of the critics, unless
    ``critic_lr`` is given)."""
    critic_lr: float | None = None
    """Adam learning rate of the critics (None: ``lr``)."""
    batch_size: int = 256
    """Transitions per gradient step."""
    init_alpha: float = 1.0
    """Initial entropy temperature."""
    autotune_alpha: bool = True
    """Tune the temperature toward the target entropy -|A|; False keeps ``init_alpha`` fixed."""
    crossq: bool = False
    """CrossQ's critics (Bhatt et al. 2024): batch renormalisation in every critic layer, no
    target networks, and (s, a) and (s', a') rows in one joint batch so that both share its
    statistics; the target is that forward pass's (s', a') half, held constant."""
    renorm_warmup: int = 100_000
    """CrossQ: training calls of a batch-renorm layer before it corrects toward its running
    statistics (plain batch normalisation until then, as SBX's)."""
    policy_delay: int = 1
    """Gradient steps of the critics per step of the actor and the temperature (CrossQ: 3)."""
    adam_b1: float = 0.9
    """Adam's first-moment decay for the actor and the critics (CrossQ: 0.5)."""
    preference_weight: float = 0.5
    """Weight of the preference-shaped actor term (eq. 8) when it is switched on."""
    log_prob_floor_per_dim: float = -3.0
    """Eq. 8's push away from non-preferred actions stops below this log-density per dim."""


def paper_config(**overrides: Any) -> SACConfig:
    """The paper's network sizes (actor 64 64, critics 64), other fields as given or default."""
    sizes = {"actor_hidden": PAPER_ACTOR_HIDDEN, "critic_hidden": PAPER_CRITIC_HIDDEN}
    return SACConfig(**(sizes | overrides))


class Batch(struct.PyTreeNode):
    """A minibatch of transitions.

    obs/next_obs ``[B, O]``, act ``[B, A]``, reward ``[B]``, terminal ``[B]`` (1.0 where the
    episode terminated; a time-limit truncation is 0.0 and bootstraps), absorbing_reward
    ``[B]``: on a terminal row, the reward of every step spent in the absorbing state the
    episode ended in (0.0 elsewhere, and for the true reward, which pays nothing after a fall).
    """

    obs: jax.Array
    act: jax.Array
    reward: jax.Array
    terminal: jax.Array
    next_obs: jax.Array
    absorbing_reward: jax.Array


class PreferenceBatch(struct.PyTreeNode):
    """States of labeled segments for the preference-shaped actor term (paper eq. 8).

    preferred_obs ``[B, O]``: states of preferred segments; nonpreferred_obs ``[B, O]`` and
    nonpreferred_act ``[B, A]``: states and the actions taken in non-preferred segments.
    """

    preferred_obs: jax.Array
    nonpreferred_obs: jax.Array
    nonpreferred_act: jax.Array


class LabeledStates(struct.PyTreeNode):
    """Every labeled state, on the device, to draw :class:`PreferenceBatch` es from in a jit.

    preferred_obs ``[P, O]``; nonpreferred_obs ``[Q, O]`` and nonpreferred_act ``[Q, A]``,
    of which the first ``preferred_count`` / ``nonpreferred_count`` rows (0-d int32, both
    positive) are real and the rest padding. Build it with :meth:`from_arrays`, once per
    feedback round: padding to a capacity keeps the shapes, so a round's new labels do not
    recompile the jitted updates.
    """

    preferred_obs: jax.Array
    nonpreferred_obs: jax.Array
    nonpreferred_act: jax.Array
    preferred_count: jax.Array
    nonpreferred_count: jax.Array

    @classmethod
    def from_arrays(
        cls,
        preferred_obs: np.ndarray,
        nonpreferred_obs: np.ndarray,
        nonpreferred_act: np.ndarray,
        capacity: int | None = None,
    ) -> LabeledStates:
        """Pad ``[P, O]``, ``[Q, O]``, ``[Q, A]`` to ``capacity`` rows (default: the smallest
        power of two >= max(P, Q), so shapes change, and the updates recompile, rarely)."""
        p, q = len(preferred_obs), len(nonpreferred_obs)
        if p == 0 or q == 0 or len(nonpreferred_act) != q:
            raise ValueError(
                f"labeled states need preferred and non-preferred rows (got {p} preferred, "
                f"{q} non-preferred states and {len(nonpreferred_act)} actions)"
            )
        rows = capacity if capacity is not None else 1 << (max(p, q) - 1).bit_length()
        if rows < max(p, q):
            raise ValueError(f"capacity {rows} is below the {max(p, q)} labeled states given")

        def pad(a: np.ndarray) -> jax.Array:
            a = np.asarray(a, np.float32)
            return jnp.asarray(
                np.concatenate([a, np.zeros((rows - len(a), *a.shape[1:]), a.dtype)])
            )

        return cls(
            preferred_obs=pad(preferred_obs),
            nonpreferred_obs=pad(nonpreferred_obs),
            nonpreferred_act=pad(nonpreferred_act),
            preferred_count=jnp.asarray(p, jnp.int32),
            nonpreferred_count=jnp.asarray(q, jnp.int32),
        )


class Actor(nn.Module):
    """Trunk of the tanh-squashed diagonal Gaussian policy: obs ``[B, O]`` -> mean, log-std.

    Both outputs are ``[B, A]`` and belong to the Gaussian *before* the tanh; the squashing
    and the rescaling to the action box happen in :func:`sample_action` and friends.
    """

    hidden: tuple[int, ...]
    act_dim: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        mean, log_std = jnp.split(MLP(self.hidden, 2 * self.act_dim)(obs), 2, axis=-1)
        # Soft clamp (as CleanRL): keeps gradients alive at the bounds.
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(log_std) + 1.0)
        return mean, log_std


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


# --- The policy's distribution -------------------------------------------------------------


def pre_tanh_gaussian(
    spec: SACSpec, actor_params: Params, obs: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Mean and log-std ``[B, A]`` of the pre-tanh Gaussian."""
    return cast(tuple[jax.Array, jax.Array], spec.actor.apply(actor_params, obs))


def _squashed_log_prob(
    u: jax.Array, z: jax.Array, log_std: jax.Array, log_scale_sum: float
) -> jax.Array:
    """log N(u; mean, std) - log|d(scale tanh(u) + centre)/du|, summed over ``A``: ``[B]``.

    ``z = (u - mean) / std``; log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)) is the stable
    form (no tanh saturation to 1).
    """
    per_dim = -0.5 * jnp.square(z) - log_std - 2.0 * (_LOG2 - u - jax.nn.softplus(-2.0 * u))
    return per_dim.sum(-1) - (_HALF_LOG_2PI * u.shape[-1] + log_scale_sum)


def sample_action(
    spec: SACSpec, actor_params: Params, obs: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """A reparameterised action ``[B, A]`` in the action box and its log-density ``[B]``."""
    mean, log_std = pre_tanh_gaussian(spec, actor_params, obs)
    scale, centre, log_scale_sum = spec.box()
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    u = mean + jnp.exp(log_std) * eps
    return jnp.tanh(u) * scale + centre, _squashed_log_prob(u, eps, log_std, log_scale_sum)


def action_log_prob(
    spec: SACSpec, actor_params: Params, obs: jax.Array, act: jax.Array
) -> jax.Array:
    """log pi(act | obs) ``[B]`` of given actions ``[B, A]`` (clipped off the box's edges)."""
    mean, log_std = pre_tanh_gaussian(spec, actor_params, obs)
    scale, centre, log_scale_sum = spec.box()
    y = jnp.clip((act - centre) / scale, -1.0 + 1e-4, 1.0 - 1e-4)
    u = jnp.arctanh(y)
    return _squashed_log_prob(u, (u - mean) / jnp.exp(log_std), log_std, log_scale_sum)


def deterministic_action(spec: SACSpec, actor_params: Params, obs: jax.Array) -> jax.Array:
    """The squashed mean action ``[B, A]`` (for evaluation)."""
    mean, _ = pre_tanh_gaussian(spec, actor_params, obs)
    scale, centre, _ = spec.box()
    return jnp.tanh(mean) * scale + centre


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


# --- The losses ----------------------------------------------------------------------------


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


# --- State and one update ------------------------------------------------------------------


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
            loss = loss + spec.config.preference_weight * pref_loss
            m = m | pref_m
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


# --- The device-held replay buffer ---------------------------------------------------------


class Replay(struct.PyTreeNode):
    """Circular buffer of the learner's columns, on the device; capacity ``C`` rows.

    obs/next_obs ``[C, O]``, act ``[C, A]``, reward ``[C]`` (what the learner trains on: set it
    from the reward model with ``replay.replace(reward=...)`` after a relabel computed
    outside), terminal ``[C]`` (terminated, not truncated), absorbing_reward ``[C]`` (see
    :class:`Batch`; set by a relabel too), ``size`` (rows filled) and ``pos``
    (next row written), 0-d int32. Adding N rows per vector step keeps the host buffer's
    layout ``row = (t % capacity) * n_envs + env`` when ``C`` is a multiple of N. Episode
    bookkeeping, true reward and sim states stay on the host, out of the learner's reach.
    """

    obs: jax.Array
    act: jax.Array
    reward: jax.Array
    terminal: jax.Array
    next_obs: jax.Array
    absorbing_reward: jax.Array
    size: jax.Array
    pos: jax.Array

    @property
    def capacity(self) -> int:
        return int(self.reward.shape[0])


def replay_init(capacity: int, obs_dim: int, act_dim: int) -> Replay:
    """An empty buffer of ``capacity`` rows."""
    f32 = jnp.float32
    return Replay(
        obs=jnp.zeros((capacity, obs_dim), f32),
        act=jnp.zeros((capacity, act_dim), f32),
        reward=jnp.zeros((capacity,), f32),
        terminal=jnp.zeros((capacity,), f32),
        next_obs=jnp.zeros((capacity, obs_dim), f32),
        absorbing_reward=jnp.zeros((capacity,), f32),
        size=jnp.zeros((), jnp.int32),
        pos=jnp.zeros((), jnp.int32),
    )


def _replay_add(
    replay: Replay,
    obs: jax.Array,
    act: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    next_obs: jax.Array,
    absorbing_reward: jax.Array | None = None,
) -> Replay:
    n = obs.shape[0]
    capacity = replay.capacity
    rows = (replay.pos + jnp.arange(n)) % capacity
    f32 = jnp.float32
    if absorbing_reward is None:
        absorbing_reward = jnp.zeros((n,), f32)
    return replay.replace(
        obs=replay.obs.at[rows].set(obs.astype(f32)),
        act=replay.act.at[rows].set(act.astype(f32)),
        reward=replay.reward.at[rows].set(reward.astype(f32)),
        terminal=replay.terminal.at[rows].set(terminal.astype(f32)),
        next_obs=replay.next_obs.at[rows].set(next_obs.astype(f32)),
        absorbing_reward=replay.absorbing_reward.at[rows].set(absorbing_reward.astype(f32)),
        size=jnp.minimum(replay.size + n, capacity),
        pos=(replay.pos + n) % capacity,
    )


@partial(jax.jit, donate_argnums=(0,))
def replay_add(
    replay: Replay,
    obs: jax.Array,
    act: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    next_obs: jax.Array,
    absorbing_reward: jax.Array | None = None,
) -> Replay:
    """Store N rows (one vector step): obs/next_obs ``[N, O]``, act ``[N, A]``,
    reward/terminal/absorbing_reward ``[N]`` (the last 0 if not given), N <= capacity; the
    oldest rows are overwritten once full. ``replay`` is donated (updated in place)."""
    return _replay_add(replay, obs, act, reward, terminal, next_obs, absorbing_reward)


LEARNER_COLUMNS = ("obs", "act", "reward", "terminal", "next_obs", "absorbing_reward")
"""The per-row columns of :class:`Replay`."""


def replay_to_numpy(replay: Replay) -> dict[str, np.ndarray | int]:
    """The filled rows as numpy arrays plus ``capacity``/``size``/``pos`` (for a checkpoint)."""
    n = int(replay.size)
    out: dict[str, np.ndarray | int] = {
        name: np.asarray(getattr(replay, name)[:n]) for name in LEARNER_COLUMNS
    }
    return out | {"capacity": replay.capacity, "size": n, "pos": int(replay.pos)}


def replay_from_numpy(saved: dict[str, Any]) -> Replay:
    """Inverse of :func:`replay_to_numpy`."""
    obs = np.asarray(saved["obs"])
    replay = replay_init(int(saved["capacity"]), obs.shape[1], np.asarray(saved["act"]).shape[1])
    n = int(saved["size"])
    return replay.replace(
        **{
            name: getattr(replay, name).at[:n].set(np.asarray(saved[name]))
            for name in LEARNER_COLUMNS
            if name in saved  # a checkpoint from before absorbing states: zeros, as it trained
        },
        size=jnp.asarray(n, jnp.int32),
        pos=jnp.asarray(int(saved["pos"]), jnp.int32),
    )


@partial(jax.jit, static_argnames=("batch_size",))
def sample_batch(replay: Replay, key: jax.Array, batch_size: int) -> Batch:
    """``batch_size`` rows drawn uniformly, with replacement, from rows ``[0, size)``.

    ``size`` must be positive.
    """
    idx = jax.random.randint(key, (batch_size,), 0, replay.size)
    return Batch(
        obs=replay.obs[idx],
        act=replay.act[idx],
        reward=replay.reward[idx],
        terminal=replay.terminal[idx],
        next_obs=replay.next_obs[idx],
        absorbing_reward=replay.absorbing_reward[idx],
    )


@partial(jax.jit, static_argnames=("batch_size",))
def sample_preference_batch(
    labeled: LabeledStates, key: jax.Array, batch_size: int
) -> PreferenceBatch:
    """``batch_size`` preferred states and, independently, ``batch_size`` non-preferred
    state-action pairs, uniform with replacement from the real (unpadded) rows."""
    i_key, j_key = jax.random.split(key)
    i = jax.random.randint(i_key, (batch_size,), 0, labeled.preferred_count)
    j = jax.random.randint(j_key, (batch_size,), 0, labeled.nonpreferred_count)
    return PreferenceBatch(
        preferred_obs=labeled.preferred_obs[i],
        nonpreferred_obs=labeled.nonpreferred_obs[j],
        nonpreferred_act=labeled.nonpreferred_act[j],
    )


# --- PEBBLE's unsupervised pre-training ---------------------------------------------------

KNN_K = 5
"""The k of PEBBLE's k-nearest-neighbour state entropy (Lee et al. 2021 use 5)."""
KNN_REFERENCE = 1024
"""Stored states each update's k-NN distances are measured against (a fresh uniform draw)."""


def state_entropy_reward(obs: jax.Array, reference: jax.Array, k: int = KNN_K) -> jax.Array:
    """PEBBLE's intrinsic reward ``[B]``: log(1 + distance from each of ``obs`` ``[B, O]`` to
    its k-th nearest neighbour among ``reference`` ``[K, O]``), divided by its standard
    deviation over the batch (PEBBLE divides by a running one). It is high where states are
    rare, so maximising it spreads the states the policy visits (a particle estimate of the
    state entropy, Singh et al. 2003; Liu & Abbeel 2021)."""
    d2 = (
        jnp.square(obs).sum(-1, keepdims=True)
        - 2.0 * obs @ reference.T
        + jnp.square(reference).sum(-1)[None, :]
    )
    kth = -jax.lax.top_k(-d2, k)[0][:, -1]  # the k-th smallest squared distance
    reward = jnp.log1p(jnp.sqrt(jnp.maximum(kth, 0.0)))
    return jax.lax.stop_gradient(reward / (reward.std() + 1e-6))


# --- N updates in one call -----------------------------------------------------------------


def step_keys(key: jax.Array, i: int | jax.Array) -> tuple[jax.Array, jax.Array]:
    """The sampling key and the update key of gradient step ``i`` of :func:`update_many`.

    Step i draws its minibatch with ``sample_batch(replay, sample_key, batch_size)`` (and its
    preference batch, if any, with ``fold_in(sample_key, 1)``) and passes ``update_key`` to
    :func:`update`, so a test can replay the same steps one by one.
    """
    sample_key, update_key = jax.random.split(jax.random.fold_in(key, i))
    return sample_key, update_key


def _update_many(
    state: SACState,
    replay: Replay,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None,
    intrinsic: jax.Array | bool | None = None,
) -> tuple[SACState, Metrics]:
    batch_size = state.spec.config.batch_size

    def step(i: int | jax.Array, state: SACState) -> tuple[SACState, Metrics, Metrics]:
        sample_key, update_key = step_keys(key, i)
        batch = sample_batch(replay, sample_key, batch_size)
        if intrinsic is not None and intrinsic is not False:
            # PEBBLE's pre-training: the reward is the k-NN state entropy of s'.
            def entropy_reward() -> jax.Array:
                ref_key = jax.random.fold_in(sample_key, 2)
                ref = replay.next_obs[jax.random.randint(ref_key, (KNN_REFERENCE,), 0, replay.size)]
                return state_entropy_reward(batch.next_obs, ref)

            reward = jax.lax.cond(intrinsic, entropy_reward, lambda: batch.reward)
            batch = batch.replace(reward=reward, absorbing_reward=batch.absorbing_reward * 0)
        pref = None
        if labeled is not None:
            pref = sample_preference_batch(labeled, jax.random.fold_in(sample_key, 1), batch_size)
        return _update_parts(state, batch, update_key, pref)

    Carry = tuple[SACState, Metrics, Metrics]

    def one_step(i: jax.Array, carry: Carry) -> Carry:
        state, critic_metrics, actor_metrics = step(i, carry[0])
        add = partial(jax.tree.map, jnp.add)
        return state, add(carry[1], critic_metrics), add(carry[2], actor_metrics)

    shapes = jax.eval_shape(step, 0, state)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes[1:])
    # A Python-int count becomes a scan (unrolled by XLA when it is 1); a traced one a while.
    state, critic_sum, actor_sum = jax.lax.fori_loop(0, num_updates, one_step, (state, *zeros))
    # The actor's metrics are the mean over the steps that moved it (policy_delay);
    # ``actor_updates`` stays a count: 0 when none did.
    count = jnp.maximum(num_updates, 1).astype(jnp.float32)
    actor_count = jnp.maximum(actor_sum["actor_updates"], 1.0)
    actor_mean = {k: v if k == "actor_updates" else v / actor_count for k, v in actor_sum.items()}
    return state, jax.tree.map(lambda m: m / count, critic_sum) | actor_mean


@partial(jax.jit, static_argnames=("num_updates",), donate_argnums=(0,))
def update_many(
    state: SACState,
    replay: Replay,
    key: jax.Array,
    num_updates: int,
    labeled: LabeledStates | None = None,
) -> tuple[SACState, Metrics]:
    """``num_updates`` gradient steps, each on a fresh uniform minibatch of ``replay``.

    One jitted call (a loop inside XLA); keys per step as :func:`step_keys` says. With
    ``labeled``, every step also takes the eq. 8 term on a preference batch. Metrics: the mean
    over the steps. ``state`` is donated.
    """
    return _update_many(state, replay, key, num_updates, labeled)


def _add_update_act(
    state: SACState,
    replay: Replay,
    obs: jax.Array,
    act: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    next_obs: jax.Array,
    policy_obs: jax.Array,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None,
    absorbing_reward: jax.Array | None = None,
    intrinsic: jax.Array | bool | None = None,
) -> tuple[SACState, Replay, jax.Array, Metrics]:
    update_key, act_key = jax.random.split(key)
    replay = _replay_add(replay, obs, act, reward, terminal, next_obs, absorbing_reward)
    # num_updates is traced, so the updates are a while loop that XLA cannot unroll. Unrolled
    # (a static count of 1), XLA fuses the row write into the minibatch gathers, which then
    # read the buffer from before the write, so the whole buffer gets copied (~1 ms per 100k
    # rows per call, measured; an optimization_barrier does not stop it on CPU).
    state, metrics = _update_many(state, replay, update_key, num_updates, labeled, intrinsic)
    action, _ = sample_action(
        state.spec, state.actor_params, policy_obs.astype(jnp.float32), act_key
    )
    return state, replay, action, metrics


@partial(jax.jit, donate_argnums=(0, 1))
def add_update_act(
    state: SACState,
    replay: Replay,
    obs: jax.Array,
    act: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    next_obs: jax.Array,
    policy_obs: jax.Array,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None = None,
    absorbing_reward: jax.Array | None = None,
) -> tuple[SACState, Replay, jax.Array, Metrics]:
    """One env step's learner work in one call: store, update, act.

    Stores the vector step (as :func:`replay_add`, ``absorbing_reward`` included), takes
    ``num_updates`` gradient steps (as :func:`update_many`, with the first of
    ``jax.random.split(key)``) and samples the next
    actions ``[N, A]`` for ``policy_obs`` ``[N, O]`` with the updated actor (the second).
    ``policy_obs`` is ``next_obs`` except where an episode ended and the env reset.
    ``num_updates`` is traced, not static: one compilation serves every count (0 included,
    for steps before learning starts). ``state`` and ``replay`` are donated.
    """
    return _add_update_act(
        state,
        replay,
        obs,
        act,
        reward,
        terminal,
        next_obs,
        policy_obs,
        key,
        num_updates,
        labeled,
        absorbing_reward,
    )


@partial(jax.jit, static_argnames=("spec", "deterministic"))
def act(
    spec: SACSpec,
    actor_params: Params,
    obs: jax.Array,
    key: jax.Array,
    deterministic: bool = False,
) -> jax.Array:
    """Actions ``[N, A]`` in the action box for obs ``[N, O]``: sampled, or the squashed mean."""
    obs = obs.astype(jnp.float32)
    if deterministic:
        return deterministic_action(spec, actor_params, obs)
    return sample_action(spec, actor_params, obs, key)[0]


# --- A stateful convenience wrapper ----------------------------------------------------------


@partial(jax.jit, static_argnames=("spec", "deterministic"))
def _act_split(
    spec: SACSpec, actor_params: Params, obs: jax.Array, key: jax.Array, deterministic: bool
) -> tuple[jax.Array, jax.Array]:
    key, sub = jax.random.split(key)
    return act(spec, actor_params, obs, sub, deterministic), key


@partial(jax.jit, static_argnames=("num_updates",), donate_argnums=(0,))
def _update_many_split(
    state: SACState,
    replay: Replay,
    key: jax.Array,
    num_updates: int,
    labeled: LabeledStates | None,
) -> tuple[SACState, Metrics, jax.Array]:
    key, sub = jax.random.split(key)
    state, metrics = _update_many(state, replay, sub, num_updates, labeled)
    return state, metrics, key


@partial(jax.jit, donate_argnums=(0, 1))
def _add_update_act_split(
    state: SACState,
    replay: Replay,
    obs: jax.Array,
    act: jax.Array,
    reward: jax.Array,
    terminal: jax.Array,
    next_obs: jax.Array,
    policy_obs: jax.Array,
    key: jax.Array,
    num_updates: int | jax.Array,
    labeled: LabeledStates | None,
    absorbing_reward: jax.Array | None,
    intrinsic: jax.Array | None,
) -> tuple[SACState, Replay, jax.Array, Metrics, jax.Array]:
    key, sub = jax.random.split(key)
    out = _add_update_act(
        state,
        replay,
        obs,
        act,
        reward,
        terminal,
        next_obs,
        policy_obs,
        sub,
        num_updates,
        labeled,
        absorbing_reward,
        intrinsic,
    )
    return (*out, key)


class SAC:
    """The learner's state and its key, behind numpy in and numpy out.

    The key is split inside each jitted call (it comes back with the result), so a call costs
    one dispatch. ``state_dict`` / ``load_state_dict`` give plain numpy pytrees for pickling.
    """

    def __init__(
        self,
        obs_dim: int,
        act_low: np.ndarray,
        act_high: np.ndarray,
        config: SACConfig,
        key: jax.Array,
    ) -> None:
        self.spec = SACSpec.from_box(obs_dim, act_low, act_high, config)
        init_key, self._key = jax.random.split(key)
        self.state = init_state(self.spec, init_key)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions ``[N, A]`` for observations ``[N, O]``."""
        action, self._key = _act_split(
            self.spec, self.state.actor_params, obs, self._key, deterministic
        )
        return np.asarray(action)

    def update_many(self, replay: Replay, n: int, labeled: LabeledStates | None = None) -> Metrics:
        """``n`` gradient steps on minibatches of ``replay`` (see :func:`update_many`)."""
        self.state, metrics, self._key = _update_many_split(
            self.state, replay, self._key, n, labeled
        )
        return metrics

    def add_update_act(
        self,
        replay: Replay,
        obs: np.ndarray,
        act: np.ndarray,
        reward: np.ndarray,
        terminal: np.ndarray,
        next_obs: np.ndarray,
        policy_obs: np.ndarray,
        n: int,
        labeled: LabeledStates | None = None,
        absorbing_reward: np.ndarray | None = None,
        intrinsic: bool | None = None,
    ) -> tuple[Replay, np.ndarray, Metrics]:
        """Store a vector step, take ``n`` updates, return the next actions (see
        :func:`add_update_act`). ``replay`` is donated: keep the returned one.

        ``intrinsic`` (PEBBLE's pre-training): the updates learn from the k-NN state entropy
        of the stored states instead of their reward (:func:`state_entropy_reward`). A run
        that ever pre-trains passes a bool every step (one compilation serves both); None
        leaves the switch out of the compiled call."""
        self.state, replay, action, metrics, self._key = _add_update_act_split(
            self.state,
            replay,
            obs,
            act,
            reward,
            terminal,
            next_obs,
            policy_obs,
            self._key,
            n,
            labeled,
            absorbing_reward,
            None if intrinsic is None else jnp.asarray(intrinsic),
        )
        return replay, np.asarray(action), metrics

    def reset_critics(self) -> None:
        """Fresh critics, target critics and critic optimiser (PEBBLE, after pre-training: the
        critics learned the value of the intrinsic reward, not of r̂). The actor, the
        temperature and their optimisers are kept."""
        self._key, sub = jax.random.split(self._key)
        fresh = init_state(self.spec, sub)
        self.state = self.state.replace(
            critic_params=fresh.critic_params,
            target_critic_params=fresh.target_critic_params,
            critic_stats=fresh.critic_stats,
            critic_opt_state=fresh.critic_opt_state,
        )

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimiser moments, temperature, step and key as numpy arrays."""
        state = flax.serialization.to_state_dict(self.state)
        return {"state": jax.tree.map(np.asarray, state), "key": np.asarray(_key_data(self._key))}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave, into a SAC of the same sizes."""
        state = dict(saved["state"])
        # A checkpoint from before CrossQ has no critic_stats: a SAC's are empty.
        state.setdefault("critic_stats", {})
        restored = flax.serialization.from_state_dict(self.state, state)
        mine = jax.tree.map(jnp.shape, self.state)
        theirs = jax.tree.map(np.shape, restored)
        if mine != theirs:
            raise ValueError(
                "the checkpoint's SAC has other network or action sizes than this one "
                f"(obs {self.spec.obs_dim}, act {self.spec.act_dim}, "
                f"actor {self.spec.config.actor_hidden}, critic {self.spec.config.critic_hidden})"
            )
        self.state = jax.tree.map(jnp.asarray, restored)
        data = jnp.asarray(saved["key"])
        if _is_typed_key(self._key):
            data = jax.random.wrap_key_data(data, impl=jax.random.key_impl(self._key))
        self._key = data


def _is_typed_key(key: jax.Array) -> bool:
    return jnp.issubdtype(key.dtype, jax.dtypes.prng_key)


def _key_data(key: jax.Array) -> jax.Array:
    return jax.random.key_data(key) if _is_typed_key(key) else key
