"""What does the learner's objective say of a run's final behaviour? Discounted values.

An evaluation scores a policy by its undiscounted true return over up to 1000 steps; the
learner maximises a return discounted by ``gamma`` (0.99: a horizon of ~100 steps) of its own
reward. On Hopper a policy that stands still earns ~1 a step for 1000 steps, and one that
dives forward ~2 a step for 50-250 steps: evaluated, 1000 against 150-1000; discounted, ~100
against ~100-350. This script measures that for the final policies of finished runs.

For each run it rolls out the final deterministic policy (``checkpoints/final.ckpt``) for
``--episodes`` episodes (the evaluation's seeds) and reports the undiscounted true return, the
episode length and the discounted true return from the first state (a fall ends it: the true
reward pays nothing after). Then, for every run that learned a reward model (its state in
``checkpoints/latest.ckpt``), the discounted value of every run's episodes under that r̂ as
the learner saw it: normalised, a fall entering the absorbing state, whose r̂ is paid every
step after (``r̂_abs / (1 - gamma)``). Read along a row: which behaviour that reward model
ranks first; along the diagonal: what each run's own reward says of its own policy. Last, for
each r̂, Spearman's correlation of its values of the policies with the true reward's, and
the rank it gives its own run's policy (1: the learner found the best of these behaviours
under the reward it was given).

    python benchmarks/discounted_values.py results/grid100k/Hopper-v5/pebble/s0 \
        results/grid100k/Hopper-v5/human-100/s2 results/grid100k/Hopper-v5/real-reward/s0 \
        [--episodes 5] [--name discounted_values]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref import checkpoint
from gapref.build import load_policy
from gapref.config import TrainConfig, resume_config
from gapref.envs import make_env
from gapref.evaluation import evaluate
from gapref.preference.reward_model import RewardModel

EVAL_SEED = 10_000
"""The first evaluation episode's seed (train.py evaluates from 10_000 + step)."""


def rollouts(run: Path, env_id: str, episodes: int) -> list[dict[str, np.ndarray]]:
    """The final deterministic policy's episodes, as an evaluation runs them: observations,
    actions, true rewards and whether each ended in a fall."""
    env = make_env(env_id)
    out: list[dict[str, np.ndarray]] = []
    evaluate(load_policy(run, "final"), env, episodes, EVAL_SEED, trajectories=out)
    env.close()
    return out


def discounted(rewards: np.ndarray, gamma: float, after: float = 0.0, fell: bool = False) -> float:
    """sum_t gamma^t r_t, plus ``after`` every step past a fall (the absorbing state)."""
    value = float(rewards @ gamma ** np.arange(len(rewards)))
    if fell:
        value += gamma ** len(rewards) * after / (1.0 - gamma)
    return value


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two samples without ties (Pearson's of their ranks)."""
    return float(np.corrcoef(np.argsort(np.argsort(a)), np.argsort(np.argsort(b)))[0, 1])


def reward_model_of(run: Path, cfg: TrainConfig, obs_dim: int, act_dim: int) -> RewardModel | None:
    """The run's reward model as its last checkpoint saved it (None for a real-reward run)."""
    if not cfg.feedback.uses_preferences:
        return None
    state, _ = checkpoint.load(run / "checkpoints")
    model = RewardModel(obs_dim, act_dim, seed=cfg.seed + 1, config=cfg.reward)
    model.load_state_dict(state["feedback"]["reward_model"])  # type: ignore[index]
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished run directories")
    parser.add_argument("--episodes", type=int, default=5, help="episodes per policy")
    parser.add_argument("--name", default="discounted_values", help="results file name")
    args = parser.parse_args()
    if args.episodes <= 0:
        parser.error(f"--episodes {args.episodes} is not accepted; it must be positive.")
    for run in args.runs:
        if not (run / "checkpoints" / "final.ckpt").is_file():
            parser.error(f"{run} has no checkpoints/final.ckpt; pass finished run directories.")
    names = [f"{run.parent.name}/{run.name}" for run in args.runs]  # method/seed
    if len(set(names)) != len(names):
        parser.error("two runs share a method/seed name; pass runs of one env's grid.")
    cfgs = [resume_config(run) for run in args.runs]
    gamma = cfgs[0].sac.gamma
    episodes = {name: rollouts(run, cfg.env, args.episodes) for name, run, cfg in
                zip(names, args.runs, cfgs, strict=True)}  # fmt: skip
    policies: dict[str, dict[str, float]] = {}
    for name, eps in episodes.items():
        policies[name] = {
            "return": float(np.mean([e["reward"].sum() for e in eps])),
            "length": float(np.mean([len(e["reward"]) for e in eps])),
            "falls": float(np.mean([bool(e["fell"]) for e in eps])),
            "discounted_true": float(np.mean([discounted(e["reward"], gamma) for e in eps])),
        }
        print(f"{name}: " + ", ".join(f"{k} {v:.2f}" for k, v in policies[name].items()))
    obs_dim = episodes[names[0]][0]["obs"].shape[1]
    act_dim = episodes[names[0]][0]["act"].shape[1]
    under: dict[str, dict[str, float]] = {}
    for name, run, cfg in zip(names, args.runs, cfgs, strict=True):
        model = reward_model_of(run, cfg, obs_dim, act_dim)
        if model is None:
            continue
        held = model.absorbing_reward()
        under[name] = {"absorbing_reward": held}
        for other, eps in episodes.items():
            values = [
                discounted(model.reward(e["obs"], e["act"]), gamma, held, bool(e["fell"]))
                for e in eps
            ]
            under[name][other] = float(np.mean(values))
    print(f"\ndiscounted value (gamma {gamma}) of each policy (columns) under each r̂ (rows)")
    print(f"{'':>16}" + "".join(f"{other:>16}" for other in names))
    for name, row in under.items():
        print(f"{name:>16}" + "".join(f"{row[other]:>16.1f}" for other in names))
    print(
        f"{'true reward':>16}" + "".join(f"{policies[o]['discounted_true']:>16.1f}" for o in names)
    )
    true = np.array([policies[o]["discounted_true"] for o in names])
    print("\nper r̂: its order of the policies against the true reward's (Spearman), the rank it")
    print("gives its own run's policy, and its absorbing reward")
    for name, row in under.items():
        scores = np.array([row[o] for o in names])
        row["spearman_with_true"] = spearman(scores, true)
        row["own_rank"] = int((scores > row[name]).sum()) + 1
        print(
            f"{name:>16}: Spearman {row['spearman_with_true']:+.2f}, own policy "
            f"{row['own_rank']} of {len(names)}, r̂_abs {row['absorbing_reward']:.2f}"
        )
    path = save(
        args.name,
        {"gamma": gamma, "episodes": args.episodes, "policies": policies, "under_reward": under},
    )
    print(f"saved {path}")


if __name__ == "__main__":
    main()
