"""Is gapref's JAX SAC as good a learner as SBX's, step for step, with the same settings?

Trains both on the true reward with one env copy, the same networks (actor and critics
256 256), batch (256), learning rate (3e-4), random warm-up (``--learning-starts``) and one
gradient step per env step, and evaluates the deterministic policy over 5 episodes every
``--eval-every`` steps. It separates "the port learns worse than a known-good SAC" from
"SAC with these settings learns this slowly here": the first is a bug, the second a choice
of defaults. The two sides run one after the other in this process, each on one XLA thread.

``--algo crossq`` compares the CrossQ critics instead (batch-renormalised, no target networks;
each side with its CrossQ defaults: lr 1e-3, Adam b1 0.5, an actor step every 3rd update), at
``--critic-width`` units per layer (CrossQ's paper: 2048; 256 is SAC's cost on a CPU).

    python benchmarks/sac_parity.py --env Hopper-v5 --steps 60000 --seed 0
    python benchmarks/sac_parity.py --algo crossq --sides sbx --steps 100000
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from _common import save  # type: ignore[import-not-found]  # noqa: E402

EPISODES = 5


def evaluate(predict, env_id: str, seed: int) -> float:  # type: ignore[no-untyped-def]
    env = gym.make(env_id)
    returns = []
    for i in range(EPISODES):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(predict(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def run_sbx(args: argparse.Namespace) -> dict:
    from sbx import SAC, CrossQ

    env_id, steps, every = args.env, args.steps, args.eval_every
    width = [args.critic_width] * 2
    model = (CrossQ if args.algo == "crossq" else SAC)(
        "MlpPolicy",
        gym.make(env_id),
        seed=args.seed,
        learning_starts=args.learning_starts,
        policy_kwargs={"net_arch": {"pi": [256, 256], "qf": width}},
        verbose=0,
    )
    curve, start = [], time.monotonic()
    for done in range(every, steps + 1, every):
        model.learn(every, reset_num_timesteps=False)
        ret = evaluate(lambda o: model.predict(o, deterministic=True)[0], env_id, 10_000)
        curve.append((done, ret))
        print(f"sbx    {done:>7} steps: {ret:8.1f}", flush=True)
    return {"curve": curve, "wall_seconds": time.monotonic() - start}


def run_gapref(args: argparse.Namespace) -> dict:
    from gapref.config import train_config
    from gapref.train import run

    with tempfile.TemporaryDirectory() as tmp:
        cfg = train_config(
            learner=args.algo,  # the learner's own settings (lr, policy delay, Adam's b1)
            env=args.env,
            method="real-reward",
            steps=args.steps,
            seed=args.seed,
            out=Path(tmp) / "run",
            num_envs=1,
            learning_starts=args.learning_starts,
            eval_every=args.eval_every,
            eval_episodes=EPISODES,
            actor_hidden=(256, 256),
            critic_hidden=(args.critic_width, args.critic_width),
            progress=False,
        )
        start = time.monotonic()
        run(cfg)
        wall = time.monotonic() - start
        rows = [json.loads(line) for line in (Path(tmp) / "run" / "metrics.jsonl").open()]
    curve = [(r["step"], r["eval/return_mean"]) for r in rows if "eval/return_mean" in r]
    for done, ret in curve:
        print(f"gapref {done:>7} steps: {ret:8.1f}", flush=True)
    return {"curve": curve, "wall_seconds": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--learning-starts", type=int, default=5_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--algo", choices=("sac", "crossq"), default="sac")
    parser.add_argument("--critic-width", type=int, default=256)
    parser.add_argument(
        "--sides", default="gapref,sbx", help="comma-separated, of gapref and sbx, run in order"
    )
    args = parser.parse_args()
    runners = {"gapref": run_gapref, "sbx": run_sbx}
    names = [name.strip() for name in args.sides.split(",") if name.strip()]
    unknown = [name for name in names if name not in runners]
    if unknown or not names:
        parser.error(f"--sides {args.sides!r}: give some of {', '.join(runners)}")
    sides = {name: runners[name](args) for name in names}
    final = {name: side["curve"][-1][1] for name, side in sides.items()}
    tag = "" if args.algo == "sac" else f"_{args.algo}{args.critic_width}"
    path = save(
        f"sac_parity{tag}_{args.env}_{args.steps}_s{args.seed}_{'+'.join(names)}",
        vars(args) | sides,
    )
    print(f"wrote {path}")
    for name, value in final.items():
        print(f"final_return_{name}={value:.1f}")


if __name__ == "__main__":
    main()
