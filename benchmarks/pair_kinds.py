"""Which pairs teach an r̂ that tells a reaching policy from one that stops short?

On an env whose episodes are one segment long and each have their own goal (Reacher-v5), fit
r̂ once on 700 oracle-labeled pairs cut from the same episodes in different ways, then ask it
what matters to a policy: does it prefer ``--reference``'s policy (real-reward's) over
``--other``'s (one that stops short of the target; by default the reference's actions
halved), from the same 30 starts, as the true return does? The episodes are a mix of five
behaviours (uniformly random actions at scales 1, 0.3 and 0.1, and the reference policy with
Gaussian action noise 0.3 and 1), 600 each.

    python benchmarks/pair_kinds.py --reference RUN [--other RUN] [--kinds whole:700 same10:700]

Kinds: ``whole`` (two whole episodes), ``segH`` (H-step stretches of two episodes), ``halves``
(the two halves of one episode), ``sameH`` (two H-step stretches of one episode at random
starts). ``--save KIND PATH`` keeps that kind's r̂ for a policy to be trained on it:

    python benchmarks/pair_kinds.py --reference RUN --kinds same10:700 \\
        --save same10 /tmp/rhat.pkl
    GAPREF_FIXED_REWARD=/tmp/rhat.pkl gapref train --env Reacher-v5 --steps 20000 \\
        --method behaviour-reward --behaviour-fn benchmarks/pair_kinds.py:fixed_reward

(the policy learns on the fixed r̂; the run's ``eval/env_return_mean`` is the true return).
"""

from __future__ import annotations

import argparse
import os
import pickle
import warnings
from pathlib import Path
from typing import Any

import numpy as np

Episode = tuple[np.ndarray, np.ndarray, np.ndarray]
EPISODES_PER_BEHAVIOUR = 600
_FIXED: Any = None


def fixed_reward(obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray, data: Any) -> float:
    """A behaviour score: the r̂ saved at ``$GAPREF_FIXED_REWARD`` (normalised as trained)."""
    global _FIXED
    if _FIXED is None:
        from gapref.preference.reward_model import RewardModel

        state = pickle.loads(Path(os.environ["GAPREF_FIXED_REWARD"]).read_bytes())
        _FIXED = RewardModel(int(state["obs_dim"]), int(state["act_dim"]), seed=1)
        _FIXED.load_state_dict(state["model"])
    x = obs[None].astype(np.float32), action[None].astype(np.float32)
    return float(_FIXED.reward(*x)[0])


def pairs_of(kind: str, eps: list[Episode], n: int, rng: np.random.Generator) -> list[Any]:
    from same_episode_pairs import segment  # type: ignore[import-not-found]

    steps = len(eps[0][2])
    out = []
    for i in range(n):
        one, two = eps[2 * i], eps[2 * i + 1]
        if kind == "whole":
            out.append((segment(one), segment(two)))
        elif kind == "halves":
            half = steps // 2
            out.append((segment(one, slice(0, half)), segment(one, slice(half, 2 * half))))
        elif kind.startswith("same"):
            h = int(kind[4:])
            a, b = rng.choice(steps - h + 1, size=2, replace=False)
            out.append((segment(one, slice(a, a + h)), segment(one, slice(b, b + h))))
        elif kind.startswith("seg"):
            h = int(kind[3:])
            a, b = rng.integers(0, steps - h + 1, size=2)
            out.append((segment(one, slice(a, a + h)), segment(two, slice(b, b + h))))
        else:
            raise SystemExit(f"kind {kind!r} is not accepted; use whole, halves, sameH or segH")
    return out


def main() -> None:
    warnings.filterwarnings("ignore")
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--reference", type=Path, required=True, help="a real-reward run")
    parser.add_argument(
        "--other",
        type=Path,
        default=None,
        help="a run whose policy stops short (default: the reference's actions halved)",
    )
    parser.add_argument("--kinds", nargs="+", default=["whole:700", "halves:700", "same10:700"])
    parser.add_argument(
        "--save",
        nargs=2,
        metavar=("KIND", "PATH"),
        action="append",
        default=[],
        help="keep KIND's r̂ at PATH (repeatable)",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from _common import save  # type: ignore[import-not-found]
    from learned_reward_probe import episodes  # type: ignore[import-not-found]
    from reward_inputs import labeled  # type: ignore[import-not-found]
    from same_episode_pairs import rollouts  # type: ignore[import-not-found]

    from gapref.build import load_policy
    from gapref.envs import make_env
    from gapref.preference.reward_model import RewardModel
    from gapref.rundir import RunDir

    env_id = str(RunDir(args.reference).read_config()["env"])
    good = load_policy(args.reference)
    other = load_policy(args.other) if args.other else None
    rng = np.random.default_rng(args.seed)
    act_dim = int(np.prod(make_env(env_id).action_space.shape))

    def noisy(scale: float) -> Any:
        return lambda o: np.clip(
            good.act(o[None], deterministic=True)[0] + scale * rng.normal(size=act_dim), -1, 1
        ).astype(np.float32)

    def uniform(scale: float) -> Any:
        return lambda o: (scale * rng.uniform(-1, 1, act_dim)).astype(np.float32)

    eps: list[Episode] = []
    for i, act in enumerate([uniform(1.0), uniform(0.3), uniform(0.1), noisy(0.3), noisy(1.0)]):
        eps += rollouts(env_id, act, EPISODES_PER_BEHAVIOUR, 1000 * (i + 1))
    eps = [eps[i] for i in rng.permutation(len(eps))]
    a = episodes(env_id, lambda o: good.act(o[None], deterministic=True)[0], 30, 7000)
    if other is not None:
        b = episodes(env_id, lambda o: other.act(o[None], deterministic=True)[0], 30, 7000)
    else:
        b = episodes(env_id, lambda o: 0.5 * good.act(o[None], deterministic=True)[0], 30, 7000)
    true_share = float(np.mean([x[2] > y[2] for x, y in zip(a, b, strict=True)]))
    print(f"{env_id}: the true return prefers the reference in {true_share:.2f} of 30 starts")
    results: dict[str, Any] = {"env": env_id, "true_prefers_reference": true_share, "kinds": {}}
    for spec in args.kinds:
        kind, _, count = spec.partition(":")
        n = int(count or 700)
        model = RewardModel(a[0][0].shape[1], act_dim, seed=1)
        model.fit(labeled(pairs_of(kind, eps, n, rng), rng), np.random.default_rng(args.seed))
        prefers = float(
            np.mean(
                [
                    model.reward(x[0], x[1]).sum() > model.reward(y[0], y[1]).sum()
                    for x, y in zip(a, b, strict=True)
                ]
            )
        )
        results["kinds"][spec] = prefers
        print(f"  {spec:12s}: r̂ prefers the reference in {prefers:.2f}", flush=True)
        paths = [where for what, where in args.save if what == kind]
        if paths:
            obs = np.concatenate([e[0] for e in eps])
            model.update_normalisation(obs, np.concatenate([e[1] for e in eps]))
            state = {"obs_dim": obs.shape[1], "act_dim": act_dim, "model": model.state_dict()}
        for path in paths:
            Path(path).write_bytes(pickle.dumps(state))
            print(f"  saved {kind}'s r̂ to {path}")
    print(f"written: {save(f'pair_kinds_{env_id}', results)}")


if __name__ == "__main__":
    main()
