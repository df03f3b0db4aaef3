"""Normalised scores of a grid's cells: (R - R_0) / (R_real - R_0), per env and method.

R is a cell's final return (the mean of its last three evaluations, as every grid table),
R_real real-reward's at the same seed and steps, and R_0 the untrained policy's evaluation:
the actor each cell starts from (its seed's initialisation), evaluated as the trainer
evaluates at step 0 (the same episodes and env seeds), before any
learning. On tasks where doing nothing scores well (Reacher: about -12, uniform random actions
-45) only a score against R_0 says whether preferences taught anything.

    python benchmarks/normalised_score.py results/clean20k [--envs Reacher-v5,...]
        [--name clean20k/normalised_score] [--reference results/other-grid]

``--reference``: the grid whose real-reward cells (and R_0) score this one's, where a variant
ran into a folder of its own (the same env, steps and seeds). ``--episodes N``: every final
policy and R_0 evaluated anew on the same N starts (it needs the cells' checkpoints, which
``benchmarks/keep_cells.py`` does not keep): one 10-episode evaluation of Reacher's random
targets moves by more than the gaps it measures.

Writes a markdown table to stdout and the numbers to ``results/<name>.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.build import load_policy
from gapref.config import resume_config
from gapref.envs import make_env
from gapref.evaluation import evaluate
from gapref.experiments.aggregate import cell_summary
from gapref.experiments.backends import run_state
from gapref.metrics import EVAL_MEAN
from gapref.rl.agent import SAC

REFERENCE = "real-reward"


EVAL_SEED = 10_000  # the trainer's first evaluation's env seed (step 0)


def final_return(cell: Path, episodes: int | None = None) -> float | None:
    """A finished cell's R (None while it runs or never ran): the mean of its last three
    logged evaluations (the final-return window every grid table uses), or with ``episodes``
    its saved final policy evaluated anew on that many episodes from the starts R_0 is
    evaluated on (:data:`EVAL_SEED`), the same for every cell."""
    if run_state(cell) != "done":
        return None
    if episodes is not None:
        env = make_env(resume_config(cell).env)
        return evaluate(load_policy(cell), env, episodes, seed=EVAL_SEED)[EVAL_MEAN]
    return cell_summary(cell)["final_return"]


def untrained_return(cell: Path, episodes: int | None = None) -> float:
    """R_0 of a cell: its seed's initial actor, evaluated as the trainer does at step 0 (on
    ``episodes`` episodes from the same starts where given)."""
    cfg = resume_config(cell)
    env = make_env(cfg.env)
    obs_dim = int(np.prod(env.observation_space.shape or ()))
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    sac = SAC(obs_dim, low, high, cfg.sac, jax.random.key(cfg.seed))
    return evaluate(sac, env, episodes or cfg.eval_episodes, seed=EVAL_SEED)[EVAL_MEAN]


def score_env(
    env_dir: Path, reference_dir: Path | None = None, episodes: int | None = None
) -> dict[str, object]:
    ref = (reference_dir or env_dir) / REFERENCE
    seeds = sorted(p.name for p in ref.glob("s*") if final_return(p) is not None)
    r0 = {s: untrained_return(ref / s, episodes) for s in seeds}
    real = {s: final_return(ref / s, episodes) for s in seeds}
    rows: dict[str, object] = {}
    for method_dir in sorted(p for p in env_dir.iterdir() if p.is_dir()):
        finals = {s: final_return(method_dir / s, episodes) for s in seeds}
        done = [s for s in seeds if finals[s] is not None]
        if not done:
            continue
        per_seed = [
            (finals[s] - r0[s]) / (real[s] - r0[s])  # type: ignore[operator]
            for s in done
        ]
        rows[method_dir.name] = {
            "seeds": done,
            "final": [round(finals[s], 2) for s in done],  # type: ignore[arg-type]
            "final_mean": round(float(np.mean([finals[s] for s in done])), 2),
            "score_per_seed": [round(x, 3) for x in per_seed],
            "score_mean": round(float(np.mean(per_seed)), 3),
            "score_std": round(float(np.std(per_seed)), 3),
        }
    return {"untrained": {s: round(r0[s], 2) for s in seeds}, "methods": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("grid", type=Path, help="a gapref reproduce --out directory")
    parser.add_argument("--envs", default=None, help="comma-separated env ids (default: all)")
    parser.add_argument(
        "--name", default=None, help="results file (default: <grid>/normalised_score)"
    )
    parser.add_argument(
        "--reference",
        type=Path,
        default=None,
        help="a grid whose real-reward cells score this one's (default: the grid itself)",
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="evaluate every final policy and R_0 anew on this many episodes from one set of "
        "starts (default: read each cell's last logged evaluation, 10 episodes from its own)",
    )
    args = parser.parse_args()
    if not args.grid.is_dir():
        raise SystemExit(f"{args.grid} is not a directory; pass a gapref reproduce --out folder")
    envs = (
        args.envs.split(",")
        if args.envs
        else sorted(
            p.name for p in (args.reference or args.grid).iterdir() if (p / REFERENCE).is_dir()
        )
    )
    results: dict[str, object] = {}
    print("| env | method | final (mean) | score (R - R_0) / (R_real - R_0) | per seed |")
    print("| --- | --- | --- | --- | --- |")
    for env in envs:
        ref = args.reference / env if args.reference else None
        if not ((ref or args.grid / env) / REFERENCE).is_dir():
            raise SystemExit(f"{ref or args.grid / env} has no {REFERENCE} cells to score against")
        results[env] = out = score_env(args.grid / env, ref, args.episodes)
        r0 = out["untrained"]
        print(f"| {env} | untrained (R_0) | {np.mean(list(r0.values())):.1f} | 0 | |")  # type: ignore[union-attr]
        for method, row in out["methods"].items():  # type: ignore[union-attr]
            print(
                f"| {env} | {method} | {row['final_mean']:.1f} | "
                f"{row['score_mean']:.2f} ± {row['score_std']:.2f} | "
                f"{', '.join(f'{x:.2f}' for x in row['score_per_seed'])} |"
            )
    path = save(args.name or f"{args.grid.name}/normalised_score", results)
    print(f"\nwritten: {path}")


if __name__ == "__main__":
    main()
