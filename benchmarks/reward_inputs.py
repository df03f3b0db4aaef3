"""What the reward model learns from clean labels with raw and with standardised inputs.

For each env and seed: 5,000 steps of uniformly random actions (what every run's first fit
sees: ``--learning-starts``) go into the replay buffer; ``--labels`` pairs of ``--segment``-step
segments are answered by the oracle (the higher true return); one reward fit runs with raw
inputs (``--no-reward-input-norm``) and one with inputs standardised over the labeled segments
(the default), from the same labels, and each orders 500 fresh pairs of the same buffer.

    python benchmarks/reward_inputs.py --envs Reacher-v5,Hopper-v5,HalfCheetah-v5,Walker2d-v5 \\
        [--seeds 3] [--labels 175] [--segment 50] [--name reward_inputs]

On Reacher-v5 the joint velocities (std ~8) sit beside the fingertip-target vector the reward
reads (std ~0.15); the script prints each feature's std so that the scales can be seen.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.data.replay import ReplayBuffer
from gapref.envs import make_vec_env, vec_sim_states
from gapref.preference.reward_model import RewardModel, RewardModelConfig
from gapref.teachers.oracle import OracleTeacher
from gapref.types import LabeledPairs, Segment

NUM_ENVS = 6
RANDOM_STEPS = 5_000


def random_buffer(env_id: str, seed: int) -> ReplayBuffer:
    """RANDOM_STEPS env steps of uniform random actions, laid out as the trainer lays them."""
    rng = np.random.default_rng(seed)
    envs = make_vec_env(env_id, NUM_ENVS)
    obs, _ = envs.reset(seed=seed)
    act_dim = int(envs.single_action_space.shape[0])  # type: ignore[index]
    steps = RANDOM_STEPS // NUM_ENVS
    buffer = ReplayBuffer(steps, NUM_ENVS, obs.shape[1], act_dim, vec_sim_states(envs).shape[1])
    episode_step = np.zeros(NUM_ENVS, np.int64)
    for _ in range(steps):
        act = rng.uniform(-1, 1, (NUM_ENVS, act_dim)).astype(np.float32)
        states = vec_sim_states(envs)
        next_obs, reward, terminated, truncated, info = envs.step(act)
        done = terminated | truncated
        real_next = next_obs.copy()
        for i in np.flatnonzero(done):
            real_next[i] = info["final_obs"][i]
        buffer.add(obs, act, reward, terminated, real_next, states, episode_step)
        episode_step = np.where(done, 0, episode_step + 1)
        obs = next_obs
    envs.close()
    return buffer


def pairs_of(segments: list[Segment]) -> list[tuple[Segment, Segment]]:
    half = len(segments) // 2
    return list(zip(segments[:half], segments[half:], strict=True))


def labeled(pairs: list[tuple[Segment, Segment]], rng: np.random.Generator) -> LabeledPairs:
    return LabeledPairs.from_labels(pairs, OracleTeacher().label(pairs, rng))


def measure(env_id: str, seed: int, n_labels: int, segment: int) -> dict[str, object]:
    buffer = random_buffer(env_id, seed)
    rng = np.random.default_rng(seed)
    data = labeled(pairs_of(buffer.sample_segments(2 * n_labels, segment, rng)), rng)
    fresh = pairs_of(buffer.sample_segments(1000, segment, rng))
    out: dict[str, object] = {}
    for name, norm in (("raw", False), ("standardised", True)):
        model = RewardModel(
            buffer.obs_dim, buffer.act_dim, seed=seed + 1, config=RewardModelConfig(input_norm=norm)
        )
        fit = model.fit(data, np.random.default_rng(seed))
        out[name] = {
            "fresh_accuracy": round(model.oracle_accuracy(fresh), 3),
            "val_accuracy": round(fit.val_accuracy, 3),
            "epochs": fit.epochs,
        }
    out["feature_std"] = np.round(buffer.obs[: len(buffer)].std(0), 3).tolist()
    return out


def main() -> None:
    warnings.filterwarnings("ignore")  # MuJoCo's deprecation notes on some envs' XML
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", default="Reacher-v5,Hopper-v5,HalfCheetah-v5,Walker2d-v5")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--labels", type=int, default=175)
    parser.add_argument("--segment", type=int, default=50)
    parser.add_argument("--name", default="reward_inputs")
    args = parser.parse_args()
    for flag, value in (
        ("--seeds", args.seeds),
        ("--labels", args.labels),
        ("--segment", args.segment),
    ):
        if value < 1:
            parser.error(f"{flag} {value} is too few; it must be an integer >= 1")
    results: dict[str, object] = {"labels": args.labels, "segment": args.segment}
    print("| env | raw inputs | standardised | per seed (raw / standardised) |")
    print("| --- | --- | --- | --- |")
    for env_id in args.envs.split(","):
        runs = [measure(env_id, seed, args.labels, args.segment) for seed in range(args.seeds)]
        results[env_id] = runs
        raw = [r["raw"]["fresh_accuracy"] for r in runs]  # type: ignore[index]
        std = [r["standardised"]["fresh_accuracy"] for r in runs]  # type: ignore[index]
        print(
            f"| {env_id} | {np.mean(raw):.3f} ± {np.std(raw):.3f} | "
            f"{np.mean(std):.3f} ± {np.std(std):.3f} | "
            f"{', '.join(f'{a:.2f} / {b:.2f}' for a, b in zip(raw, std, strict=True))} |",
            flush=True,
        )
        path = save(args.name, results)  # after each env: a stopped run keeps what it measured
    print(f"\nwritten: {path}")


if __name__ == "__main__":
    main()
