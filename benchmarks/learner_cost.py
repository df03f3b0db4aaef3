"""What a gradient step of CrossQ costs against one of SAC, and what the preference-shaped
actor term (eq. 8, the person's presets) adds to CrossQ's, in the same process.

The learners get the same Hopper-sized problem (11 observations, 3 actions), actor and
critics 256 × 256, batch 256 and a filled device replay buffer (and, for the eq. 8 term,
5000 labeled states: 100 labels of 50-step segments); the script alternates rounds of
``--calls`` jitted calls of 6 updates each (one vector step of the default 6 env copies) and
prints the median milliseconds per update of each, ``preference_over_crossq=<ratio>``, and
``crossq_over_sac=<ratio>`` last. One XLA thread, as a grid worker.

    python benchmarks/learner_cost.py
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _common import save  # type: ignore[import-not-found]  # noqa: E402

from gapref.rl import agent as A  # noqa: E402
from gapref.rl import buffers as B  # noqa: E402
from gapref.rl import sac as S  # noqa: E402
from gapref.rl import spec as SP  # noqa: E402

OBS, ACT, ROWS, UPDATES = 11, 3, 10_000, 6
CROSSQ = SP.SACConfig(crossq=True, policy_delay=3, adam_b1=0.5, lr=1e-3)
LEARNERS = {"sac": SP.SACConfig(), "crossq": CROSSQ, "crossq_preference": CROSSQ}
LABELED = 2500  # preferred and non-preferred states each: 100 labels of 50 steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=20, help="jitted calls per timed round")
    parser.add_argument("--rounds", type=int, default=6, help="timed rounds per learner")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    low, high = -np.ones(ACT), np.ones(ACT)
    replay = B.replay_add(
        B.replay_init(2 * ROWS, OBS, ACT),
        rng.normal(size=(ROWS, OBS)),
        rng.uniform(-1, 1, (ROWS, ACT)),
        rng.normal(size=ROWS),
        np.zeros(ROWS),
        rng.normal(size=(ROWS, OBS)),
    )
    labeled = B.LabeledStates.from_arrays(
        rng.normal(size=(LABELED, OBS)),
        rng.normal(size=(LABELED, OBS)),
        rng.uniform(-1, 1, (LABELED, ACT)),
    )
    given = {name: labeled if name.endswith("_preference") else None for name in LEARNERS}
    states = {}
    for name, config in LEARNERS.items():
        state = S.init_state(SP.SACSpec.from_box(OBS, low, high, config), jax.random.key(0))
        state, _ = A.update_many(state, replay, jax.random.key(1), UPDATES, given[name])
        states[name] = jax.block_until_ready(state)  # compiled
    seconds: dict[str, list[float]] = {name: [] for name in LEARNERS}
    for _ in range(args.rounds):
        for name in LEARNERS:
            state, started = states[name], time.perf_counter()
            for i in range(args.calls):
                state, _ = A.update_many(state, replay, jax.random.key(i), UPDATES, given[name])
            states[name] = jax.block_until_ready(state)
            seconds[name].append((time.perf_counter() - started) / (args.calls * UPDATES))
    ms = {name: 1000 * float(np.median(v)) for name, v in seconds.items()}
    ratio = ms["crossq"] / ms["sac"]
    preference = ms["crossq_preference"] / ms["crossq"]
    ratios = {"crossq_over_sac": ratio, "preference_over_crossq": preference}
    path = save("learner_cost", vars(args) | {"ms_per_update": ms} | ratios)
    for name, value in ms.items():
        print(f"{name}: {value:.2f} ms per update")
    print(f"wrote {path}")
    print(f"preference_over_crossq={preference:.2f}")
    print(f"crossq_over_sac={ratio:.2f}")


if __name__ == "__main__":
    main()
