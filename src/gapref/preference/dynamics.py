"""REED's self-predictive representation of the reward model (Metcalf et al. 2023).

Before every preference fit, each member's hidden layers learn from every stored transition,
labeled or not, that the state-action they encode predicts the next state: from the last
hidden layer ``z(s, a)`` a small head predicts the member's own embedding of ``s'``, and
the loss is the negative cosine similarity between the two after a projection (SimSiam's
form, with the target held constant, so the representation cannot collapse to a point).
The preference fit then starts from layers that already encode the dynamics, so the few
labels only have to say which of the things the layers tell apart pays, and r̂ generalises
to the states the policy goes to next along the directions the dynamics make distinct.
REED reports 50 labels matching earlier methods' 500 on the Control Suite.

gapref's reward members read ``[s; a]`` in one first layer, where REED's read ``s`` and
``a`` in two encoders; the embedding of ``s'`` is the first hidden layer with the action's
inputs at their (standardised) mean, ``relu(W_s s' + b)``: the state half of that layer.
REED's head: a linear map from ``z`` to that embedding, a shared projection, and a
two-layer predictor on the predicted side (bottleneck a quarter of the projection here,
an eighth in REED's code). Its published runs take one epoch of the buffer with SGD at
3e-4 each time; gapref takes ``--reward-dynamics-steps`` Adam steps at the reward model's
rate, so a fit's cost does not grow with the buffer.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gapref.preference.fit import Params, from_numpy, to_numpy
from gapref.preference.reward_fns import standardised
from gapref.rl.nets import torch_uniform_init

PROJECTION = 128
"""Width of the space the predicted and the actual next-state embeddings are compared in."""

BATCH = 128
"""Transitions per member in each step (REED's)."""

Head = dict[str, dict[str, jax.Array]]
"""The predictor's layers, each ``{"kernel": [n, in, out], "bias": [n, out]}``."""


def _dense(layer: dict[str, jax.Array], x: jax.Array) -> jax.Array:
    """Each member's affine layer on its own rows: ``x`` ``[n, B, in]`` -> ``[n, B, out]``."""
    return jnp.einsum("nbi,nio->nbo", x, layer["kernel"]) + layer["bias"][:, None]


def hidden_layers(params: Params, x: jax.Array) -> jax.Array:
    """Each member's last hidden layer ``z(s, a)`` ``[n, B, h]`` of state-actions ``x``
    ``[n, B, O + A]`` (a batch per member)."""
    layers = params["params"]["members"]
    h = standardised(params, x)
    for i in range(len(layers) - 1):
        h = jax.nn.relu(_dense(layers[f"Dense_{i}"], h))
    return h


def state_embedding(params: Params, obs: jax.Array) -> jax.Array:
    """Each member's embedding of states ``obs`` ``[n, B, O]``: its first hidden layer with
    the action's standardised inputs at 0 (their mean), ``[n, B, h_1]``."""
    first = params["params"]["members"]["Dense_0"]
    state_half = {"kernel": first["kernel"][:, : obs.shape[-1]], "bias": first["bias"]}
    return jax.nn.relu(_dense(state_half, standardised(params, obs)))


def init_head(params: Params, key: jax.Array) -> Head:
    """A fresh head for the members of ``params``: to the state embedding, the projection,
    the predictor's hidden and output layers; torch's uniform init, each member its own."""
    layers = params["params"]["members"]
    n, _, first = layers["Dense_0"]["kernel"].shape
    last = layers[f"Dense_{len(layers) - 2}"]["kernel"].shape[-1]
    sizes = {
        "to_state": (last, first),
        "project": (first, PROJECTION),
        "predict_hidden": (PROJECTION, PROJECTION // 4),
        "predict_out": (PROJECTION // 4, PROJECTION),
    }
    head: Head = {}
    for name, (fan_in, out) in sizes.items():
        key, k_key, b_key = jax.random.split(key, 3)
        init = torch_uniform_init(fan_in)
        head[name] = {"kernel": init(k_key, (n, fan_in, out)), "bias": init(b_key, (n, out))}
    return head


def _cosine(a: jax.Array, b: jax.Array) -> jax.Array:
    a = a / jnp.maximum(jnp.linalg.norm(a, axis=-1, keepdims=True), 1e-8)
    b = b / jnp.maximum(jnp.linalg.norm(b, axis=-1, keepdims=True), 1e-8)
    return (a * b).sum(-1)


def self_predictive_loss(
    params: Params, head: Head, x: jax.Array, next_obs: jax.Array
) -> jax.Array:
    """REED's loss, summed over members: the negative cosine similarity between the head's
    prediction from ``z(s, a)`` and the projected embedding of ``s'``, held constant.
    ``x`` ``[n, B, O + A]``, ``next_obs`` ``[n, B, O]``; each member's term is in [-1, 1]."""
    predicted = _dense(head["project"], _dense(head["to_state"], hidden_layers(params, x)))
    predicted = _dense(head["predict_out"], jax.nn.relu(_dense(head["predict_hidden"], predicted)))
    target = jax.lax.stop_gradient(_dense(head["project"], state_embedding(params, next_obs)))
    return -_cosine(predicted, target).mean(-1).sum()


@partial(jax.jit, static_argnums=(0,), donate_argnums=(2, 3))
def dynamics_steps(
    lr: float,
    fixed: Params,
    trained: tuple[Params, Head],
    opt_state: optax.OptState,
    x: jax.Array,
    next_obs: jax.Array,
    idx: jax.Array,
) -> tuple[tuple[Params, Head], optax.OptState, jax.Array]:
    """Adam steps of :func:`self_predictive_loss`, step t on rows ``idx[t]`` ``[n, B]`` of
    ``x`` ``[N, O + A]`` and ``next_obs`` ``[N, O]``. ``trained`` is (the members' layers, a
    reward model's ``params["params"]``, the head), donated; ``fixed`` is the rest of its
    parameters (the standardisation), read, never moved. Returns the two trained, the
    optimiser state and each step's loss per member ``[T]``."""
    optimizer = optax.adam(lr)

    def loss(t: tuple[Params, Head], rows: jax.Array) -> jax.Array:
        return self_predictive_loss({**fixed, "params": t[0]}, t[1], x[rows], next_obs[rows])

    def step(
        carry: tuple[tuple[Params, Head], optax.OptState], rows: jax.Array
    ) -> tuple[tuple[tuple[Params, Head], optax.OptState], jax.Array]:
        t, state = carry
        value, grads = jax.value_and_grad(loss)(t, rows)
        updates, state = optimizer.update(grads, state, t)
        return (optax.apply_updates(t, updates), state), value / rows.shape[0]

    (trained, opt_state), losses = jax.lax.scan(step, (trained, opt_state), idx)
    return trained, opt_state, losses


class SelfPredictive:
    """The head and its Adam state, kept across fits; :meth:`train` moves a reward model's
    members before its preference fit."""

    def __init__(self, params: Params, steps: int, lr: float, key: jax.Array) -> None:
        self.steps, self.lr = steps, lr
        self.head = init_head(params, key)
        self.opt_state = optax.adam(lr).init((params["params"], self.head))

    def train(
        self,
        params: Params,
        transitions: tuple[np.ndarray, np.ndarray, np.ndarray],
        rng: np.random.Generator,
    ) -> tuple[Params, float]:
        """``steps`` steps on uniform draws (per member) of the stored ``transitions``
        (obs ``[N, O]``, act ``[N, A]``, next obs ``[N, O]``); the members' new parameters
        and the mean loss of the last tenth of the steps (-1: next states predicted
        exactly)."""
        obs, act, next_obs = (np.asarray(a, np.float32) for a in transitions)
        if len(obs) == 0:
            raise ValueError("REED's steps need at least one stored transition")
        n = params["params"]["members"]["Dense_0"]["kernel"].shape[0]
        idx = rng.integers(0, len(obs), size=(self.steps, n, BATCH), dtype=np.int32)
        x = np.concatenate([obs, act], -1)
        fixed = {k: v for k, v in params.items() if k != "params"}
        (members, self.head), self.opt_state, losses = dynamics_steps(
            self.lr,
            fixed,
            (params["params"], self.head),
            self.opt_state,
            jnp.asarray(x),
            jnp.asarray(next_obs),
            jnp.asarray(idx),
        )
        tail = np.asarray(losses)[-max(1, self.steps // 10) :]
        return {**params, "params": members}, float(tail.mean())

    def state_dict(self) -> dict[str, Any]:
        return {"head": to_numpy(self.head), "opt_state": to_numpy(self.opt_state)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.head = from_numpy(self.head, state["head"])
        self.opt_state = from_numpy(self.opt_state, state["opt_state"])
