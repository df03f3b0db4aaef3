"""Does the held-out loss end a reward fit before it has learned? A first fit with and without
a burn-in (``--reward-min-updates``).

For each seed: 5,000 steps of uniformly random actions go into the replay buffer (what a run's
first fit sees, ``--learning-starts``); ``--labels`` pairs are cut as the run cuts them (on
Reacher-v5 two 10-step stretches of one episode, its default) and answered by the oracle; one
fit runs per ``--min-updates`` value from the same labels and the same initial members. Each r̂
then orders 500 fresh pairs of the same kind, and its per-step reward is regressed on the true
reward's two terms over the buffer: Reacher-v5's reward is −distance − ‖a‖², so an r̂ that
weighs effort as the true reward does has an effort/distance weight ratio of 1.

    python benchmarks/reward_fit_burn_in.py [--env Reacher-v5] [--seeds 3] [--labels 345] \\
        [--min-updates 0 500] [--name reward_fit_burn_in]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from _common import save  # type: ignore[import-not-found]
from reward_inputs import labeled, random_buffer  # type: ignore[import-not-found]

from gapref.config import train_config
from gapref.data.segments import sample_pairs
from gapref.envs import make_env
from gapref.feedback.config import SAME_EPISODE_SPAN, segment_length_of
from gapref.preference.reward_model import RewardModel, RewardModelConfig


def reward_terms(env_id: str, next_obs: np.ndarray, act: np.ndarray) -> np.ndarray | None:
    """Reacher's two reward terms ``[B, 2]`` (−distance, −‖a‖²) of each transition, the
    distance from the fingertip-target vector of the next observation (the env reads it after
    the step); None on another env."""
    if not env_id.startswith("Reacher"):
        return None
    return np.stack([-np.linalg.norm(next_obs[:, 8:10], axis=1), -np.square(act).sum(1)], 1)


def main() -> None:
    warnings.filterwarnings("ignore")  # MuJoCo's deprecation notes on some envs' XML
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="Reacher-v5")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--labels", type=int, default=345)
    parser.add_argument("--min-updates", type=int, nargs="+", default=[0, 500])
    parser.add_argument("--name", default=None)
    args = parser.parse_args()
    if args.seeds < 1 or args.labels < 10 or min(args.min_updates) < 0:
        parser.error("--seeds must be >= 1, --labels >= 10 and every --min-updates >= 0")
    env = make_env(args.env)
    limit = env.spec.max_episode_steps if env.spec else None
    feedback = train_config(env=args.env).feedback  # the trainer's pair kind for this env
    same = feedback.same_episode_pairs
    length = segment_length_of(feedback, env.unwrapped.dt, limit)  # type: ignore[attr-defined]
    span = SAME_EPISODE_SPAN * length if same else None
    print(f"{args.env}: {args.labels} labels of {length}-step segments, same episode: {same}")
    results: dict[str, object] = {"env": args.env, "labels": args.labels, "segment": length}
    for seed in range(args.seeds):
        buffer = random_buffer(args.env, seed)
        rng = np.random.default_rng(seed)
        data = labeled(sample_pairs(buffer, args.labels, length, rng, None, span), rng)
        fresh = sample_pairs(buffer, 500, length, rng, None, span)
        held = len(buffer)
        obs, act = buffer.obs[:held], buffer.act[:held]
        terms = reward_terms(args.env, buffer.next_obs[:held], act)
        row: dict[str, object] = {}
        for updates in args.min_updates:
            model = RewardModel(
                obs.shape[1],
                act.shape[1],
                seed=seed + 1,
                config=RewardModelConfig(min_updates=updates),
            )
            fit = model.fit(data, np.random.default_rng(seed))
            out: dict[str, float] = {
                "epochs": fit.epochs,
                "train_accuracy": round(fit.train_accuracy, 3),
                "fresh_accuracy": round(model.oracle_accuracy(fresh), 3),
            }
            text = ""
            if terms is not None:
                x = np.column_stack([terms, np.ones(len(terms))])
                w, *_ = np.linalg.lstsq(x, model.reward(obs, act), rcond=None)
                out["effort_over_distance"] = round(float(w[1] / w[0]), 3)
                text = f", effort/distance weight {out['effort_over_distance']:.2f}"
            row[str(updates)] = out
            print(
                f"  seed {seed}, min updates {updates:4d}: {fit.epochs:3d} epochs, training "
                f"accuracy {fit.train_accuracy:.2f}, fresh pairs {out['fresh_accuracy']:.2f}"
                + text,
                flush=True,
            )
        results[f"s{seed}"] = row
    for updates in args.min_updates:
        fresh_all = [results[f"s{s}"][str(updates)]["fresh_accuracy"] for s in range(args.seeds)]  # type: ignore[index]
        print(
            f"min updates {updates}: fresh pairs {np.mean(fresh_all):.3f} ± {np.std(fresh_all):.3f}"
        )
    print(f"written: {save(args.name or f'reward_fit_burn_in_{args.env}', results)}")


if __name__ == "__main__":
    main()
