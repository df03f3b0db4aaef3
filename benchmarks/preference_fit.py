"""Preference-model fits: the JAX reward model and discriminator against the torch ones.

The same labeled pairs (H-step segments, a linear true reward, oracle labels) and the same
``np.random.Generator`` seed go to both. Each fit runs a fixed number of epochs (patience above
it) so that the two do the same work; ``first`` includes JAX's compile, the others are fits of
fresh models of the same sizes, the best of ``--repeats`` interleaved rounds, in CPU seconds
and wall seconds. Compare CPU seconds: torch runs on one thread, but XLA runs its work on a
pool of as many threads as the process may use cores whatever XLA_FLAGS says (pin the command
with ``taskset -c 0`` for one core), and on a shared machine other processes stretch the wall
time. It also times the other way to jit the fit, one jitted call per minibatch, against the
jitted epoch that :mod:`gapref.learn.fit` uses. The last line is
``speedup_vs_torch=<CPU-time ratio, reward model, 300 labels, 2x64>``.

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        taskset -c 0 python benchmarks/preference_fit.py [--epochs 30] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
import torch
from _common import save  # type: ignore[import-not-found]

from gapref.learn import fit as F
from gapref.learn.discriminator import Discriminator as JaxDiscriminator
from gapref.learn.reward_model import RewardModel as JaxRewardModel
from gapref.reward_model import RewardModel as TorchRewardModel
from gapref.teachers.discriminator import Discriminator as TorchDiscriminator
from gapref.types import LabeledPairs


def pairs(n: int, h: int, obs_dim: int, act_dim: int, seed: int) -> LabeledPairs:
    """``n`` pairs of random ``h``-step segments labeled by a linear true reward."""
    rng = np.random.default_rng(seed)
    w = rng.normal(size=obs_dim + act_dim).astype(np.float32)
    seg = {
        k: rng.normal(size=(n, h, d)).astype(np.float32)
        for k, d in (("obs1", obs_dim), ("act1", act_dim), ("obs2", obs_dim), ("act2", act_dim))
    }
    ret1 = (np.concatenate([seg["obs1"], seg["act1"]], -1) @ w).sum(-1)
    ret2 = (np.concatenate([seg["obs2"], seg["act2"]], -1) @ w).sum(-1)
    return LabeledPairs(
        **seg,
        p=(ret1 > ret2).astype(np.float32),
        sources=np.array(["oracle"] * n),
        query_ids=np.arange(n),
    )


Make = Callable[[], Any]
Fit = Callable[[Any], Any]


def timed(make: Make, fit: Fit) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of ``fit`` on a fresh ``make()``. CPU time is the number to
    compare on a shared machine: other processes' load stretches the wall time, not it."""
    model = make()
    cpu, wall = time.process_time(), time.perf_counter()
    fit(model)
    return time.process_time() - cpu, time.perf_counter() - wall


def interleaved(repeats: int, variants: dict[str, tuple[Make, Fit]]) -> dict[str, float]:
    """Best CPU and wall seconds of each variant over ``repeats`` rounds; each round runs every
    variant once, one after the other, so a change in the machine's load hits all alike."""
    best: dict[str, float] = {}
    for _ in range(repeats):
        for name, (make, fit) in variants.items():
            cpu, wall = timed(make, fit)
            best[f"{name}_cpu_s"] = min(best.get(f"{name}_cpu_s", math.inf), cpu)
            best[f"{name}_wall_s"] = min(best.get(f"{name}_wall_s", math.inf), wall)
    return best


@partial(jax.jit, static_argnums=(0,))
def _one_step(
    objective: F.Objective,
    params: F.Params,
    opt_state: optax.OptState,
    data: F.PairData,
    idx: jax.Array,
    mask: jax.Array,
    key: jax.Array,
) -> tuple[F.Params, optax.OptState]:
    grads = jax.grad(objective.loss)(params, data, idx, mask, key)
    updates, opt_state = objective.optimizer().update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


@partial(jax.jit, static_argnums=(0,))
def _watch(
    objective: F.Objective, params: F.Params, data: F.PairData, idx: jax.Array, mask: jax.Array
) -> jax.Array:
    return objective.watch_loss(params, data, idx, mask)


def per_step_fit(
    model: JaxRewardModel | JaxDiscriminator,
    data: LabeledPairs,
    epochs: int,
    batch: int,
    members: int | None,
    held_fraction: float,
) -> None:
    """The alternative jit: one call per minibatch, the watched loss one call per epoch, the
    best parameters kept on the host side; the same shuffles as the models' own fits (every
    benchmark label is decided, so the discriminator's split is the reward model's)."""
    rng = np.random.default_rng(0)
    n = len(data)
    order = rng.permutation(n)
    n_held = max(1, int(round(held_fraction * n)))
    held, train = order[:n_held], order[n_held:]
    device = F.PairData.from_labeled(data)
    w_idx, w_mask = (
        jnp.asarray(a) for a in F.padded_indices(held, F.bucket(n_held, F.LEAST_WATCH))
    )
    spec, params, opt_state = model._spec, model.params, model.opt_state
    key = jax.random.key(0)
    best, best_params = math.inf, params
    for epoch in range(epochs):
        if members is None:
            perm = rng.permutation(train)
        else:
            perm = np.stack([rng.permutation(train) for _ in range(members)])
        for step, start in enumerate(range(0, len(train), batch)):
            idx, mask = F.padded_indices(perm[..., start : start + batch], batch)
            params, opt_state = _one_step(
                spec,
                params,
                opt_state,
                device,
                jnp.asarray(idx),
                jnp.asarray(mask),
                jax.random.fold_in(key, epoch * 1000 + step),
            )
        loss = float(_watch(spec, params, device, w_idx, w_mask))
        if loss < best - F.MIN_IMPROVEMENT:
            best, best_params = loss, params
    model.params, model.opt_state = best_params, opt_state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    epochs, reps = args.epochs, args.repeats
    results: dict[str, object] = {
        "epochs": epochs,
        "jax": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "cpus_usable": len(os.sched_getaffinity(0)),
        "loadavg_start": os.getloadavg()[0],
    }

    cases = [
        # name, labels, H, obs, act, hidden, batch
        ("reward_300_h50_o11_a3_2x64", 300, 50, 11, 3, (64, 64), 64),
        ("reward_700_h50_o27_a8_2x64", 700, 50, 27, 8, (64, 64), 64),
        ("reward_300_h50_o11_a3_2x256", 300, 50, 11, 3, (256, 256), 64),
    ]
    for name, n, h, o, a, hidden, batch in cases:
        data = pairs(n, h, o, a, seed=0)
        e = epochs if hidden == (64, 64) else max(2, epochs // 10)

        def fixed_epochs(model: Any, e: int = e, batch: int = batch, data: LabeledPairs = data):
            return model.fit(
                data, np.random.default_rng(0), max_epochs=e, batch_size=batch, patience=10**6
            )

        def per_step(model: Any, e: int = e, batch: int = batch, data: LabeledPairs = data):
            per_step_fit(model, data, e, batch, 3, 0.1)

        make_jax = partial(JaxRewardModel, o, a, 3, hidden, 3e-4)
        make_torch = partial(TorchRewardModel, o, a, 3, hidden, 3e-4)
        first_cpu, first_wall = timed(make_jax, fixed_epochs)  # includes the compile
        timed(make_jax, per_step)  # compile it
        row: dict[str, float] = {"epochs": e, "jax_first_cpu_s": first_cpu}
        row |= interleaved(
            reps,
            {
                "jax": (make_jax, fixed_epochs),
                "jax_per_step": (make_jax, per_step),
                "torch": (make_torch, fixed_epochs),
            },
        )
        row["speedup_vs_torch_cpu"] = row["torch_cpu_s"] / row["jax_cpu_s"]
        results[name] = row
        print(name, {k: round(v, 3) for k, v in row.items()})

    # A typical early-stopped fit with the trainer's defaults (100 epochs at most, batch 64,
    # patience 10): the two stop after different epochs (other initial weights), so per epoch.
    data = pairs(300, 50, 11, 3, seed=0)
    typical: dict[str, float] = {}
    for label, make in (
        ("jax", lambda: JaxRewardModel(11, 3)),
        ("torch", lambda: TorchRewardModel(11, 3)),
    ):
        for _ in range(reps):
            model = make()
            cpu, wall = time.process_time(), time.perf_counter()
            result = model.fit(data, np.random.default_rng(0))
            cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
            if cpu < typical.get(f"{label}_cpu_s", math.inf):
                typical |= {
                    f"{label}_cpu_s": cpu,
                    f"{label}_wall_s": wall,
                    f"{label}_epochs": result.epochs,
                    f"{label}_cpu_s_per_epoch": cpu / result.epochs,
                }
    typical["speedup_vs_torch_cpu_per_epoch"] = (
        typical["torch_cpu_s_per_epoch"] / typical["jax_cpu_s_per_epoch"]
    )
    results["reward_typical_early_stopped_300_h50_o11_a3_2x64"] = typical
    print("reward_typical_early_stopped", {k: round(v, 4) for k, v in typical.items()})

    # The discriminator: 50 human labels (gan-50's first fit), defaults, 100 epochs fixed.
    data = pairs(50, 50, 11, 3, seed=1)

    def disc_fit(model: Any) -> Any:
        return model.fit(data, np.random.default_rng(0), max_epochs=100, patience=10**6)

    def disc_per_step(model: Any) -> None:
        per_step_fit(model, data, 100, 32, None, 0.2)

    make_jd, make_td = partial(JaxDiscriminator, 11, 3), partial(TorchDiscriminator, 11, 3)
    first_cpu, _ = timed(make_jd, disc_fit)
    timed(make_jd, disc_per_step)
    row = {"epochs": 100, "jax_first_cpu_s": first_cpu}
    row |= interleaved(
        reps,
        {
            "jax": (make_jd, disc_fit),
            "jax_per_step": (make_jd, disc_per_step),
            "torch": (make_td, disc_fit),
        },
    )
    row["speedup_vs_torch_cpu"] = row["torch_cpu_s"] / row["jax_cpu_s"]
    results["discriminator_50_h50_o11_a3"] = row
    print("discriminator_50_h50_o11_a3", {k: round(v, 3) for k, v in row.items()})

    results["loadavg_end"] = os.getloadavg()[0]
    print("saved", save("preference_fit", results))
    ratio = results["reward_300_h50_o11_a3_2x64"]["speedup_vs_torch_cpu"]  # type: ignore[index]
    print(f"speedup_vs_torch={ratio:.2f}")


if __name__ == "__main__":
    main()
