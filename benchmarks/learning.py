"""Learning quality: gapref's methods against Stable-Baselines3's SAC on the true reward.

For every seed, trains gapref with each method of ``--methods`` (``--nets``: its default
networks, or the paper's) and, with ``--sb3``, Stable-Baselines3's SAC with SB3's own defaults
(actor and critics 256 256, 100 random steps), then reports the final true-reward return of
the deterministic policy over 10 episodes (mean ± std over seeds), the human labels used and
the human time billed.

    python benchmarks/learning.py --env Hopper-v5 --steps 100000 --seeds 2 --sb3

For many envs and seeds, ``gapref reproduce`` runs the gapref side as a resumable grid.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from _common import save  # type: ignore[import-not-found]


def run_gapref(
    env: str, method: str, steps: int, seed: int, nets: str, extra: dict, out: Path
) -> dict:
    from gapref.config import train_config
    from gapref.train import run

    cfg = train_config(
        **extra,
        env=env,
        method=method,
        steps=steps,
        seed=seed,
        out=out,
        nets=nets,
        progress=False,
        eval_episodes=10,
        eval_every=max(steps // 10, 1),
    )
    start = time.monotonic()
    summary = run(cfg)
    human = sum(v for k, v in summary.labels.items() if k in ("human", "simulated_human"))
    return {
        "final_return": summary.final_return,
        "human_labels": human,
        "human_seconds": summary.human_seconds,
        "labels": summary.labels,
        "wall_seconds": time.monotonic() - start,
    }


def _deterministic_return(model, env_id: str, episodes: int, seed: int) -> float:
    env = gym.make(env_id)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            act, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(act)
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def run_sb3(env_id: str, steps: int, seed: int) -> dict:
    """SB3's SAC with its defaults, evaluated as gapref's grid is: every steps/10 env steps,
    10 deterministic episodes; final = the mean of the last three evaluations."""
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    start = time.monotonic()
    model = SAC("MlpPolicy", gym.make(env_id), seed=seed, device="cpu", verbose=0)
    every = max(steps // 10, 1)
    curve = []
    while model.num_timesteps < steps:
        model.learn(min(every, steps - model.num_timesteps), reset_num_timesteps=False)
        score = _deterministic_return(model, env_id, 10, 10_000 + model.num_timesteps)
        curve.append((model.num_timesteps, score))
        print(f"  sb3-sac seed {seed} step {model.num_timesteps}: {score:.1f}", flush=True)
    return {
        "final_return": float(np.mean([score for _, score in curve[-3:]])),
        "last_return": curve[-1][1],
        "curve": curve,
        "human_labels": 0,
        "human_seconds": 0.0,
        "wall_seconds": time.monotonic() - start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument(
        "--methods",
        default="real-reward",
        help="comma-separated gapref methods; empty for SB3 alone (with --sb3)",
    )
    parser.add_argument(
        "--extra",
        nargs="*",
        default=[],
        help="gapref train settings for every gapref run, as flag=value (as gapref "
        "reproduce's), e.g. actor_objective=sac",
    )
    parser.add_argument(
        "--name",
        default=None,
        help="the result file's name under benchmarks/results (default: from env, steps, "
        "methods and seeds); name an ablation run with --extra here",
    )
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--first-seed", type=int, default=0, help="seeds run from this one")
    parser.add_argument("--nets", default="default", help="gapref's networks: default or paper")
    parser.add_argument("--sb3", action="store_true", help="also train SB3's SAC (real reward)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-learning"))
    args = parser.parse_args()
    from gapref.experiments.reproduce import parse_extra

    extra = parse_extra(args.extra)
    rows: dict[str, list[dict]] = {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for method in filter(None, args.methods.split(",")):
            out = args.out / f"{args.env}-{method}-s{seed}-{int(time.time())}"
            rows.setdefault(method, []).append(
                run_gapref(args.env, method, args.steps, seed, args.nets, extra, out)
            )
            print(method, seed, rows[method][-1], flush=True)
        if args.sb3:
            rows.setdefault("sb3-sac", []).append(run_sb3(args.env, args.steps, seed))
            print("sb3-sac", seed, rows["sb3-sac"][-1], flush=True)
    summary = {}
    print(f"\n{args.env}, {args.steps} steps, {args.seeds} seeds, gapref nets {args.nets}")
    print(f"{'method':<15} {'final return':>20} {'human labels':>13} {'human time':>11}")
    for method, runs in rows.items():
        finals = [r["final_return"] for r in runs]
        mean = statistics.fmean(finals)
        std = statistics.pstdev(finals) if len(finals) > 1 else 0.0
        labels = statistics.fmean(r["human_labels"] for r in runs)
        seconds = statistics.fmean(r["human_seconds"] for r in runs)
        summary[method] = {
            "final_return_mean": mean,
            "final_return_std": std,
            "finals": finals,
            "human_labels": labels,
            "human_seconds": seconds,
            "wall_seconds": [r["wall_seconds"] for r in runs],
        }
        print(f"{method:<15} {mean:>12.1f} ± {std:<6.1f} {labels:>13.0f} {seconds / 60:>8.1f} min")
    seeds = f"s{args.first_seed}-{args.first_seed + args.seeds - 1}"
    sides = args.methods.replace(",", "+") + ("+sb3" if args.sb3 else "")
    name = args.name or f"learning_{args.env}_{args.steps}_{sides.strip('+')}_{seeds}"
    path = save(name, {"args": {k: str(v) for k, v in vars(args).items()}, "summary": summary})
    print(f"results: {path}")


if __name__ == "__main__":
    main()
