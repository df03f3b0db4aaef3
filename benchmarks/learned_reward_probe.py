"""What a run's learned reward prefers: a good policy's episodes, or doing nothing?

For each run given: its reward model (from ``checkpoints/latest.ckpt``) scores ``--episodes``
episodes of the ``--reference`` run's final policy (deterministic) and as many episodes of
zero actions from the same starts; the share where r̂'s return prefers the policy's episode
is printed beside the true reward's share. Then each input feature's weight in r̂: the std of
r̂'s change when that feature is shuffled across the steps of those episodes, over r̂'s own std
(a feature the true reward ignores should weigh little).

    python benchmarks/learned_reward_probe.py results/clean20k/Reacher-v5/synthetic-175/s0 \\
        [RUN ...] --reference results/clean20k/Reacher-v5/real-reward/s0 [--episodes 30] \\
        [--name reward_probe_Reacher-v5]

On Reacher-v5 (features 0-3 the arm's cos/sin, 4-5 the target, 6-7 the joint velocities,
8-9 the fingertip-target vector; 10-11 the action) this showed r̂s taught by clean labels that
lean on the target's position and, in 3 of 6 runs, prefer doing nothing
(docs/experiments/reward-inputs.md).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref import checkpoint
from gapref.build import load_policy
from gapref.config import resume_config
from gapref.envs import make_env
from gapref.preference.reward_model import RewardModel
from gapref.rundir import RunDir


def episodes(env_id: str, act, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray, float]]:  # type: ignore[no-untyped-def]
    """``n`` episodes of ``act(obs)``: each one's observations, actions and true return."""
    env = make_env(env_id)
    out = []
    for i in range(n):
        obs, _ = env.reset(seed=seed + i)
        seen, acts, total, done = [], [], 0.0, False
        while not done:
            a = act(obs)
            seen.append(obs)
            acts.append(a)
            obs, reward, terminated, truncated, _ = env.step(a)
            total += float(reward)
            done = terminated or truncated
        out.append((np.array(seen, np.float32), np.array(acts, np.float32), total))
    env.close()
    return out


def reward_model_of(run: Path) -> RewardModel:
    state = checkpoint.read(RunDir(run).checkpoint("latest", checkpoint.SUFFIX))
    model = RewardModel(
        int(state["obs_dim"]), len(state["act_low"]), config=resume_config(run).reward
    )
    model.load_state_dict(state["feedback"]["reward_model"])
    return model


def main() -> None:
    warnings.filterwarnings("ignore")  # MuJoCo's deprecation notes on some envs' XML
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--reference", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--name", default="reward_probe")
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error(f"--episodes {args.episodes} is too few; it must be an integer >= 1")
    env_id = str(RunDir(args.reference).read_config()["env"])
    policy = load_policy(args.reference)
    act_dim = len(checkpoint.read(RunDir(args.reference).checkpoint("final"))["act_low"])
    good = episodes(
        env_id, lambda o: policy.act(o[None], deterministic=True)[0], args.episodes, 100
    )
    still = episodes(env_id, lambda o: np.zeros(act_dim, np.float32), args.episodes, 100)
    true_share = float(np.mean([g[2] > s[2] for g, s in zip(good, still, strict=True)]))
    obs = np.concatenate([e[0] for e in good + still])
    act = np.concatenate([e[1] for e in good + still])
    rng = np.random.default_rng(0)
    results: dict[str, object] = {"env": env_id, "reference": str(args.reference), "runs": {}}
    print(f"{env_id}: the true reward prefers the reference policy in {true_share:.2f} of pairs")
    for run in args.runs:
        model = reward_model_of(run)
        prefers = float(
            np.mean(
                [
                    model.reward(g[0], g[1]).sum() > model.reward(s[0], s[1]).sum()
                    for g, s in zip(good, still, strict=True)
                ]
            )
        )
        base = model.reward(obs, act)
        x = np.concatenate([obs, act], -1)
        weights = []
        for j in range(x.shape[1]):
            shuffled = x.copy()
            shuffled[:, j] = shuffled[rng.permutation(len(x)), j]
            moved = model.reward(shuffled[:, : obs.shape[1]], shuffled[:, obs.shape[1] :])
            weights.append(float(np.std(moved - base) / (base.std() or 1.0)))
        top = np.argsort(weights)[::-1][:4]
        results["runs"][str(run)] = {"prefers_reference": prefers, "feature_weight": weights}  # type: ignore[index]
        print(
            f"{run}: r̂ prefers the reference in {prefers:.2f}; heaviest features "
            + ", ".join(f"{j} ({weights[j]:.2f})" for j in top),
            flush=True,
        )
    results["true_prefers_reference"] = true_share
    print(f"written: {save(args.name, results)}")


if __name__ == "__main__":
    main()
