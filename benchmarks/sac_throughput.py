"""SAC training throughput: gapref's JAX SAC against SBX's and Stable-Baselines3's, one command.

Every side trains on Hopper-v5's true reward with the same networks (actor and both critics
two hidden layers of the given size), batch 256, one gradient step per env step and the same
learning start (random actions until then), one env copy. Throughput is env steps per second
over a measured window that starts after the warm-up and a few hundred untimed learning steps
(JIT compilation included there), so it counts acting, stepping MuJoCo, storing, sampling
and the SAC update. Each side runs in its own process, with XLA on one thread (JAX sides) and
torch on one thread (SB3), so none inherits another's thread pools or compiled code. The
sides take turns of ``--chunk`` env steps each, the others idle, so that load from outside
the command slows every side alike rather than whichever ran while it lasted.

gapref's variants: ``gapref`` is the training loop as it should be written, one fused jitted
call per env step (``SAC.add_update_act``: store the step, update, sample the next action);
``gapref_unfused`` is the plain loop, ``act`` / ``env.step`` / ``replay_add`` /
``update_many(n=1)``; ``gapref_vec4`` is the fused loop on a 4-copy vector env with 4 updates
per vector step (env steps counted over all copies). Ratios use ``gapref``.

    python benchmarks/sac_throughput.py [--steps 2000] [--warmup 1000] [--sizes 64 256]
                                            [--chunk 200] [--threads]

What bounds the ratios: at 2x256 one update is ~90% matmul (XLA's YNNPACK kernels, near
this CPU's single-thread peak), and SBX runs the same kernels for the same FLOPs, so gapref's
lead over SBX there is SBX's per-step overhead outside the update (~1.5 ms of ~13 ms on the
2-core EPYC of 2026-12: 1.14x). At 2x64 the update is overhead-bound and the lead is larger.

The last line is ``speedup_vs_sb3=<gapref / SB3 at the first size>``. Results, with every
chunk's rate, also go to ``benchmarks/results/sac_throughput.json``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Protocol

import numpy as np

ENV_ID = "Hopper-v5"
BATCH_SIZE = 256
UNTIMED_LEARNING_STEPS = 300
"""Learning steps after the warm-up and before the clock starts: compilation, caches."""
XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
XLA_TWO_THREADS = "--xla_cpu_multi_thread_eigen=true intra_op_parallelism_threads=2"
SIDES = ("gapref", "gapref_unfused", "gapref_vec4", "sbx", "sb3")


# --- Runners: one side, built and warmed up in its own process -----------------------------


def _flat_size(space: Any) -> int:
    return int(np.prod(space.shape))


class Runner(Protocol):
    def run(self, env_steps: int) -> None:
        """Train on ``env_steps`` more env steps (summed over copies)."""


class GaprefFused:
    """The fused loop: one ``SAC.add_update_act`` call per (vector) env step."""

    def __init__(self, hidden: int, warmup: int, seed: int, num_envs: int) -> None:
        import gymnasium as gym
        import jax

        from gapref.rl import agent as A
        from gapref.rl import buffers as B
        from gapref.rl import spec as SP

        self.envs = gym.vector.SyncVectorEnv(
            [lambda: gym.make(ENV_ID) for _ in range(num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        )
        self.envs.action_space.seed(seed)
        self.obs, _ = self.envs.reset(seed=seed)
        obs_dim = _flat_size(self.envs.single_observation_space)
        box = self.envs.single_action_space
        assert isinstance(box, gym.spaces.Box)
        config = SP.SACConfig(
            actor_hidden=(hidden, hidden), critic_hidden=(hidden, hidden), batch_size=BATCH_SIZE
        )
        self.agent = A.SAC(obs_dim, box.low, box.high, config, jax.random.key(seed))
        self.replay = B.replay_init(1_000_000 // num_envs * num_envs, obs_dim, _flat_size(box))
        self.num_envs = num_envs
        # Env steps (over all copies) before learning starts, as SB3's learning_starts.
        self.warmup_vec = warmup // num_envs
        self.t = 0
        self.act = self.envs.action_space.sample()
        self.run(warmup + UNTIMED_LEARNING_STEPS)

    def run(self, env_steps: int) -> None:
        for _ in range(env_steps // self.num_envs):
            next_obs, reward, terminated, truncated, info = self.envs.step(self.act)
            real_next_obs = next_obs
            done = terminated | truncated
            if done.any():  # SAME_STEP autoreset: next_obs is already the reset obs there
                real_next_obs = next_obs.copy()
                real_next_obs[done] = np.stack(info["final_obs"][done])
            learning = self.t >= self.warmup_vec
            self.replay, policy_act, _ = self.agent.add_update_act(
                self.replay,
                self.obs,
                self.act,
                reward.astype(np.float32),
                terminated.astype(np.float32),
                real_next_obs,
                next_obs,
                self.num_envs if learning else 0,
            )
            self.t += 1
            random = self.t < self.warmup_vec
            self.act = self.envs.action_space.sample() if random else policy_act
            self.obs = next_obs


class GaprefUnfused:
    """The plain loop: ``act``, ``env.step``, ``replay_add``, ``update_many(n=1)``."""

    def __init__(self, hidden: int, warmup: int, seed: int) -> None:
        import gymnasium as gym
        import jax

        from gapref.rl import agent as A
        from gapref.rl import buffers as B
        from gapref.rl import sac as S
        from gapref.rl import spec as SP

        self.A, self.B = A, B
        self.env = gym.make(ENV_ID)
        self.env.action_space.seed(seed)
        self.obs, _ = self.env.reset(seed=seed)
        box = self.env.action_space
        assert isinstance(box, gym.spaces.Box)
        obs_dim, act_dim = _flat_size(self.env.observation_space), _flat_size(box)
        config = SP.SACConfig(
            actor_hidden=(hidden, hidden), critic_hidden=(hidden, hidden), batch_size=BATCH_SIZE
        )
        self.spec = SP.SACSpec.from_box(obs_dim, box.low, box.high, config)
        self.key, init_key = jax.random.split(jax.random.key(seed))
        self.state = S.init_state(self.spec, init_key)
        self.replay = B.replay_init(1_000_000, obs_dim, act_dim)
        self.warmup = warmup
        self.t = 0
        self.run(warmup + UNTIMED_LEARNING_STEPS)

    def run(self, env_steps: int) -> None:
        import jax

        A, B = self.A, self.B
        for _ in range(env_steps):
            self.key, act_key, update_key = jax.random.split(self.key, 3)
            if self.t < self.warmup:
                act = self.env.action_space.sample()
            else:
                act = np.asarray(
                    A.act(self.spec, self.state.actor_params, self.obs[None], act_key)
                )[0]
            next_obs, reward, terminated, truncated, _ = self.env.step(act)
            self.replay = B.replay_add(
                self.replay,
                self.obs[None],
                act[None],
                np.array([reward], np.float32),
                np.array([terminated], np.float32),
                next_obs[None],
            )
            if self.t >= self.warmup:
                self.state, _ = A.update_many(self.state, self.replay, update_key, 1)
            self.obs = self.env.reset()[0] if terminated or truncated else next_obs
            self.t += 1
        jax.block_until_ready(self.state)


class SB3Like:
    """Stable-Baselines3's SAC (torch, one thread) or SBX's (JAX), through ``learn``."""

    def __init__(self, side: str, hidden: int, warmup: int, seed: int) -> None:
        import gymnasium as gym

        if side == "sb3":
            import torch
            from stable_baselines3 import SAC

            torch.set_num_threads(1)
            kwargs: dict[str, Any] = {"device": "cpu"}
        else:
            from sbx import SAC  # type: ignore[assignment]

            kwargs = {}
        self.model = SAC(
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
        self.model.learn(warmup + UNTIMED_LEARNING_STEPS)

    def run(self, env_steps: int) -> None:
        self.model.learn(env_steps, reset_num_timesteps=False)


def make_runner(side: str, hidden: int, warmup: int, seed: int) -> Runner:
    if side == "gapref":
        return GaprefFused(hidden, warmup, seed, num_envs=1)
    if side == "gapref_vec4":
        return GaprefFused(hidden, warmup, seed, num_envs=4)
    if side == "gapref_unfused":
        return GaprefUnfused(hidden, warmup, seed)
    return SB3Like(side, hidden, warmup, seed)


def serve(side: str, hidden: int, warmup: int, seed: int) -> None:
    """A worker: build and warm up, then time each ``RUN n`` read from stdin."""
    runner = make_runner(side, hidden, warmup, seed)
    print("READY", flush=True)
    for line in sys.stdin:
        command, *rest = line.split()
        if command == "QUIT":
            return
        start = time.perf_counter()
        runner.run(int(rest[0]))
        print(f"DONE {time.perf_counter() - start}", flush=True)


# --- The driver ----------------------------------------------------------------------------


class Worker:
    """One side's process, driven over its stdin and stdout."""

    def __init__(self, name: str, side: str, hidden: int, args: argparse.Namespace, xla: str):
        self.name = name
        self.log = tempfile.TemporaryFile("w+")  # noqa: SIM115 (closed in close())
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", side]
        cmd += ["--hidden", str(hidden), "--warmup", str(args.warmup), "--seed", str(args.seed)]
        env = os.environ | {"XLA_FLAGS": xla, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        self.proc = subprocess.Popen(
            cmd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log, text=True
        )

    def expect(self, word: str) -> str:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.startswith(word):
                return line[len(word) :].strip()
        self.log.seek(0)
        raise RuntimeError(f"the {self.name} worker stopped:\n{self.log.read()[-4000:]}")

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self.send("QUIT")
        self.proc.wait()
        self.log.close()


def measure(
    runs: list[tuple[str, str, str]], hidden: int, args: argparse.Namespace
) -> dict[str, list[float]]:
    """Seconds of each chunk of ``args.chunk`` env steps, per run, in rotating turns.

    Every worker builds and warms up first (at once: that part is untimed); then they take
    turns, one chunk each, the others idle, so that load from outside this command falls on
    every side alike instead of on whichever happened to run while it lasted.
    """
    workers = [Worker(name, side, hidden, args, xla) for side, name, xla in runs]
    try:
        for w in workers:
            w.expect("READY")
        seconds: dict[str, list[float]] = {w.name: [] for w in workers}
        for turn in range(args.steps // args.chunk):
            shift = turn % len(workers)
            for w in workers[shift:] + workers[:shift]:
                w.send(f"RUN {args.chunk}")
                seconds[w.name].append(float(w.expect("DONE ")))
    finally:
        for w in workers:
            if w.proc.poll() is None:
                w.close()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed env steps per side")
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
        "--chunk", type=int, default=200, help="env steps per turn (a multiple of 4)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--worker", choices=SIDES, help=argparse.SUPPRESS)
    parser.add_argument("--hidden", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()

    if args.worker:
        serve(args.worker, args.hidden, args.warmup, args.seed)
        return
    if args.chunk % 4 or args.steps < args.chunk:
        parser.error(f"--chunk {args.chunk} must be a multiple of 4 and at most --steps")

    began = time.perf_counter()
    results: dict[str, dict[str, float]] = {}
    chunks: dict[str, dict[str, list[float]]] = {}
    for hidden in args.sizes:
        tag = f"2x{hidden}"
        runs = [(side, side, XLA_ONE_THREAD) for side in args.sides]
        if args.threads:
            runs += [
                (side, f"{side}_xla2threads", XLA_TWO_THREADS)
                for side in ("gapref", "sbx")
                if side in args.sides
            ]
        seconds = measure(runs, hidden, args)
        row = {name: args.chunk * len(s) / sum(s) for name, s in seconds.items()}
        for name, sps in row.items():
            print(f"{name}_sps_{tag}={sps:.1f}", flush=True)
        for base in ("sbx", "sb3"):
            if "gapref" in row and base in row:
                row[f"speedup_vs_{base}"] = row["gapref"] / row[base]
        results[tag] = row
        chunks[tag] = {name: [args.chunk / x for x in s] for name, s in seconds.items()}

    from _common import save  # type: ignore[import-not-found]

    path = save(
        "sac_throughput",
        {
            "args": {k: v for k, v in vars(args).items() if k not in ("worker", "hidden")},
            "env": ENV_ID,
            "batch_size": BATCH_SIZE,
            "untimed_learning_steps": UNTIMED_LEARNING_STEPS,
            "xla_flags": XLA_ONE_THREAD,
            "versions": {p: metadata.version(p) for p in ("jax", "sbx-rl", "stable_baselines3")},
            "results": results,
            "chunk_steps_per_second": chunks,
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
