"""What tracing the learner's update costs each time it compiles, and what replaying the
traced step costs instead.

The update loop (:func:`gapref.rl.agent.update_many` and the fused store-update-act call)
traces one gradient step through flax to learn its metrics' shapes and replays that trace
as the loop's body (``jax.extend.core.jaxpr_as_fun``) instead of tracing the step a second
time. This script times both on the default learner (CrossQ, 256 x 256, a Hopper-sized
problem) in one process: ``--rounds`` fresh traces of the step through flax, each followed
by a trace of its replay, and prints the medians and their ratio last, as
``flax_over_replay=<ratio>``. One XLA thread, as a grid worker.

    python benchmarks/trace_cost.py
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import jax  # noqa: E402
import jax.extend.core as jax_core  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import save  # type: ignore[import-not-found]  # noqa: E402

from gapref.presets import LEARNERS  # noqa: E402
from gapref.rl import agent as A  # noqa: E402
from gapref.rl import buffers as B  # noqa: E402
from gapref.rl import sac as S  # noqa: E402
from gapref.rl import spec as SP  # noqa: E402

OBS, ACT = 11, 3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5, help="traces of each kind")
    args = parser.parse_args()
    config = SP.SACConfig(**LEARNERS["crossq"])  # type: ignore[arg-type]
    spec = SP.SACSpec.from_box(OBS, -np.ones(ACT), np.ones(ACT), config)
    state = S.init_state(spec, jax.random.key(0))
    replay = B.replay_init(1000, OBS, ACT)

    def fresh_step():  # type: ignore[no-untyped-def]
        # A new closure each time, as each compilation of the loop makes one: no trace cache.
        def step(i: jax.Array, st: S.SACState):  # type: ignore[no-untyped-def]
            sample_key, update_key = A.step_keys(jax.random.key(0), i)
            batch = B.sample_batch(replay, sample_key, config.batch_size)
            return S._update_parts(st, batch, update_key, None)

        return step

    leaves = jax.tree.leaves(state)
    flax_s, replay_s = [], []
    for _ in range(args.rounds + 1):  # the first round warms JAX's own caches: dropped
        started = time.perf_counter()
        traced = jax.make_jaxpr(fresh_step())(jnp.int32(0), state)
        flax_s.append(time.perf_counter() - started)
        replay_step = jax_core.jaxpr_as_fun(traced)
        started = time.perf_counter()
        jax.make_jaxpr(replay_step)(jnp.int32(0), *leaves)
        replay_s.append(time.perf_counter() - started)
    seconds = {"flax": float(np.median(flax_s[1:])), "replay": float(np.median(replay_s[1:]))}
    ratio = seconds["flax"] / seconds["replay"]
    equations = len(traced.jaxpr.eqns)
    payload = vars(args) | {"seconds": seconds, "equations": equations, "flax_over_replay": ratio}
    path = save("trace_cost", payload)
    print(f"trace through flax: {seconds['flax']:.2f} s; replay: {seconds['replay']:.2f} s")
    print(f"wrote {path}")
    print(f"flax_over_replay={ratio:.1f}")


if __name__ == "__main__":
    main()
