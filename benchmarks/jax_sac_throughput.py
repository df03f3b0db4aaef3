"""SAC training throughput: gapref's JAX SAC against SBX's and Stable-Baselines3's, one command.

Every side trains on Hopper-v5's true reward with the same networks (actor and both critics
two hidden layers of the given size), batch 256, one gradient step per env step and the same
learning start, one env copy. Throughput is env steps per second over a measured window that
starts after the random-action warm-up and after a few hundred untimed learning steps (JIT
compilation included there), so it counts acting, stepping MuJoCo, storing, sampling and the
SAC update. Each side runs in its own process, with XLA on one thread (JAX sides) and torch
on one thread (SB3), so none inherits another's thread pools or compiled code.

gapref's variants: ``gapref`` is the training loop as it should be written, one fused jitted
call per env step (``SAC.add_update_act``: store the step, update, sample the next action);
``gapref_unfused`` is the plain loop, ``act`` / ``env.step`` / ``replay_add`` /
``update_many(n=1)``; ``gapref_vec4`` is the fused loop on a 4-copy vector env with 4 updates
per vector step (env steps counted over all copies). Ratios use ``gapref``.

    python benchmarks/jax_sac_throughput.py [--steps 3000] [--warmup 1000] [--sizes 64 256]
                                            [--threads] [--repeats 1]

The last line is ``speedup_vs_sb3=<gapref / SB3 at the first size>``. Results also go to
``benchmarks/results/jax_sac_throughput.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

ENV_ID = "Hopper-v5"
BATCH_SIZE = 256
UNTIMED_LEARNING_STEPS = 300
"""Learning steps after the warm-up and before the clock starts: compilation, caches."""
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
XLA_TWO_THREADS = "--xla_cpu_multi_thread_eigen=true intra_op_parallelism_threads=2"
SIDES = ("gapref", "gapref_unfused", "gapref_vec4", "sbx", "sb3")
RESULT_PREFIX = "RESULT "


# --- Workers: each runs in its own process (python this.py --worker SIDE ...) --------------


def _gapref_fused(hidden: int, steps: int, warmup: int, seed: int, num_envs: int) -> float:
    import gymnasium as gym
    import jax
    import numpy as np

    from gapref.learn import sac as S

    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make(ENV_ID) for _ in range(num_envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    envs.action_space.seed(seed)
    obs, _ = envs.reset(seed=seed)
    obs_dim = envs.single_observation_space.shape[0]
    box = envs.single_action_space
    config = S.SACConfig(
        actor_hidden=(hidden, hidden), critic_hidden=(hidden, hidden), batch_size=BATCH_SIZE
    )
    agent = S.SAC(obs_dim, box.low, box.high, config, jax.random.key(seed))
    replay = S.replay_init(1_000_000 // num_envs * num_envs, obs_dim, box.shape[0])

    # Env steps (over all copies) before learning starts, as SB3's learning_starts counts them.
    warmup_vec = warmup // num_envs
    total_vec = warmup_vec + (UNTIMED_LEARNING_STEPS + steps) // num_envs
    timed_from = total_vec - steps // num_envs
    act = envs.action_space.sample().astype(np.float32)
    start = 0.0
    for t in range(total_vec):
        if t == timed_from:
            start = time.perf_counter()
        next_obs, reward, terminated, truncated, info = envs.step(act)
        real_next_obs = next_obs
        done = terminated | truncated
        if done.any():  # SAME_STEP autoreset: next_obs is already the reset obs there
            real_next_obs = next_obs.copy()
            real_next_obs[done] = np.stack(info["final_obs"][done])
        learning = t >= warmup_vec
        replay, policy_act, _ = agent.add_update_act(
            replay,
            obs,
            act,
            reward.astype(np.float32),
            terminated.astype(np.float32),
            real_next_obs,
            next_obs,
            num_envs if learning else 0,
        )
        act = policy_act if t + 1 >= warmup_vec else envs.action_space.sample()
        obs = next_obs
    elapsed = time.perf_counter() - start
    return (total_vec - timed_from) * num_envs / elapsed


def _gapref_unfused(hidden: int, steps: int, warmup: int, seed: int) -> float:
    import gymnasium as gym
    import jax
    import numpy as np

    from gapref.learn import sac as S

    env = gym.make(ENV_ID)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    config = S.SACConfig(
        actor_hidden=(hidden, hidden), critic_hidden=(hidden, hidden), batch_size=BATCH_SIZE
    )
    spec = S.SACSpec.from_box(obs_dim, env.action_space.low, env.action_space.high, config)
    key, init_key = jax.random.split(jax.random.key(seed))
    state = S.init_state(spec, init_key)
    replay = S.replay_init(1_000_000, obs_dim, act_dim)
    total = warmup + UNTIMED_LEARNING_STEPS + steps
    start = 0.0
    for t in range(total):
        if t == total - steps:
            start = time.perf_counter()
        key, act_key, update_key = jax.random.split(key, 3)
        if t < warmup:
            act = env.action_space.sample()
        else:
            act = np.asarray(S.act(spec, state.actor_params, obs[None], act_key))[0]
        next_obs, reward, terminated, truncated, _ = env.step(act)
        replay = S.replay_add(
            replay,
            obs[None],
            act[None],
            np.array([reward], np.float32),
            np.array([terminated], np.float32),
            next_obs[None],
        )
        if t >= warmup:
            state, _ = S.update_many(state, replay, update_key, 1)
        obs = env.reset()[0] if terminated or truncated else next_obs
    jax.block_until_ready(state)
    return steps / (time.perf_counter() - start)


def _sb3_like(side: str, hidden: int, steps: int, warmup: int, seed: int) -> float:
    import gymnasium as gym

    if side == "sb3":
        import torch
        from stable_baselines3 import SAC

        torch.set_num_threads(1)
        kwargs: dict[str, Any] = {"device": "cpu"}
    else:
        from sbx import SAC  # type: ignore[no-redef]

        kwargs = {}
    model = SAC(
        "MlpPolicy",
        gym.make(ENV_ID),
        policy_kwargs={"net_arch": [hidden, hidden]},
        batch_size=BATCH_SIZE,
        learning_starts=warmup,
        train_freq=1,
        gradient_steps=1,
        seed=seed,
        verbose=0,
        **kwargs,
    )
    model.learn(warmup + UNTIMED_LEARNING_STEPS)  # warm-up and first updates, untimed
    start = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def worker(side: str, hidden: int, steps: int, warmup: int, seed: int) -> float:
    """Env steps per second of one side at one network size."""
    if side == "gapref":
        return _gapref_fused(hidden, steps, warmup, seed, num_envs=1)
    if side == "gapref_vec4":
        return _gapref_fused(hidden, steps, warmup, seed, num_envs=4)
    if side == "gapref_unfused":
        return _gapref_unfused(hidden, steps, warmup, seed)
    return _sb3_like(side, hidden, steps, warmup, seed)


# --- The driver ----------------------------------------------------------------------------


def run_side(
    side: str, hidden: int, args: argparse.Namespace, xla_flags: str = XLA_ONE_THREAD
) -> float:
    """Run one side in a fresh process (XLA_FLAGS must be set before jax is imported)."""
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        side,
        "--hidden",
        str(hidden),
        "--steps",
        str(args.steps),
        "--warmup",
        str(args.warmup),
        "--seed",
        str(args.seed),
    ]
    env = os.environ | {"XLA_FLAGS": xla_flags, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    line = next(ln for ln in out.splitlines() if ln.startswith(RESULT_PREFIX))
    return float(json.loads(line[len(RESULT_PREFIX) :])["steps_per_second"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=3000, help="timed env steps per run")
    parser.add_argument(
        "--warmup", type=int, default=1000, help="random-action env steps first (learning_starts)"
    )
    parser.add_argument(
        "--sizes", type=int, nargs="+", default=[64, 256], help="hidden layer sizes to measure"
    )
    parser.add_argument(
        "--sides", nargs="+", default=list(SIDES), choices=SIDES, help="which learners to run"
    )
    parser.add_argument(
        "--threads",
        action="store_true",
        help="also run the JAX sides (gapref, sbx) with XLA on 2 threads instead of 1",
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="run every side this many times, interleaved, and keep each side's best (on a "
        "shared machine other work only ever slows a run down)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--worker", choices=SIDES, help=argparse.SUPPRESS)
    parser.add_argument("--hidden", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker:
        sps = worker(args.worker, args.hidden, args.steps, args.warmup, args.seed)
        print(RESULT_PREFIX + json.dumps({"steps_per_second": sps}), flush=True)
        return

    began = time.perf_counter()
    results: dict[str, dict[str, float]] = {}
    for hidden in args.sizes:
        tag = f"2x{hidden}"
        runs: list[tuple[str, str, str]] = [(side, side, XLA_ONE_THREAD) for side in args.sides]
        if args.threads:
            runs += [
                (side, f"{side}_xla2threads", XLA_TWO_THREADS)
                for side in ("gapref", "sbx")
                if side in args.sides
            ]
        row: dict[str, float] = {}
        for _ in range(args.repeats):
            for side, name, flags in runs:
                sps = run_side(side, hidden, args, flags)
                row[name] = max(sps, row.get(name, 0.0))
                print(f"{name}_sps_{tag}={sps:.1f}", flush=True)
        if args.repeats > 1:
            for _, name, _ in runs:
                print(f"best {name}_sps_{tag}={row[name]:.1f}", flush=True)
        for base in ("sbx", "sb3"):
            if "gapref" in row and base in row:
                row[f"speedup_vs_{base}"] = row["gapref"] / row[base]
        results[tag] = row

    from _common import save  # type: ignore[import-not-found]

    path = save(
        "jax_sac_throughput",
        {
            "args": {k: v for k, v in vars(args).items() if k not in ("worker", "hidden")},
            "env": ENV_ID,
            "batch_size": BATCH_SIZE,
            "untimed_learning_steps": UNTIMED_LEARNING_STEPS,
            "xla_flags": XLA_ONE_THREAD,
            "versions": {p: metadata.version(p) for p in ("jax", "sbx-rl", "stable_baselines3")},
            "results": results,
            "wall_seconds": time.perf_counter() - began,
        },
    )
    print(f"results: {path}")
    first = f"2x{args.sizes[0]}"
    for tag in [*results][1:]:
        for base in ("sbx", "sb3"):
            if f"speedup_vs_{base}" in results[tag]:
                print(f"speedup_vs_{base}_{tag}={results[tag][f'speedup_vs_{base}']:.2f}")
    if "speedup_vs_sbx" in results[first]:
        print(f"speedup_vs_sbx={results[first]['speedup_vs_sbx']:.2f}")
    if "speedup_vs_sb3" in results[first]:
        print(f"speedup_vs_sb3={results[first]['speedup_vs_sb3']:.2f}")


if __name__ == "__main__":
    main()
