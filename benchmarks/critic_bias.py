"""Does the actor fall where the critics think it stands? Each snapshot eval_collapse.py saved,
replayed: the critics' Q at the deterministic policy's own states against the discounted true
return the policy then collected from them.

    python critic_bias.py --name Hopper-v5-s1 [--episodes 2] [--gamma 0.99]

Reads ``/tmp/eval_collapse/<name>/actor-<step>.npz`` (the actor and the critics with their
running statistics, as the actor's update reads them) and the env of ``<name>``; per snapshot
it runs ``--episodes`` deterministic episodes from the trainer's evaluation starts and writes
the mean over their states of Q(s, pi(s)) (the smaller critic), of the discounted return
G(s) that followed, of Q - G, and the return, to ``results/eval_collapse/<name>-critic.json``.
A critic that scores a falling policy's states as high as a hopping one's shows that the
actor was led where the critics are wrong, not that its mean is a poor action.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import Any

import numpy as np
from _common import save

from gapref.jaxsetup import configure_jax


def nest(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    """``{"a/b/c": x}`` -> ``{"a": {"b": {"c": x}}}``."""
    tree: dict[str, Any] = {}
    for path, leaf in flat.items():
        node = tree
        *parents, last = path.split("/")
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = leaf
    return tree


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="Hopper-v5-s1")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--gamma", type=float, default=0.99)
    args = parser.parse_args()
    configure_jax(threads=1)
    import jax.numpy as jnp

    from gapref.config import train_config
    from gapref.envs import make_env
    from gapref.rl.spec import SACSpec

    folder = Path("/tmp/eval_collapse") / args.name
    env_id = args.name.rsplit("-s", 1)[0]
    env = make_env(env_id)
    cfg = train_config(env=env_id, method="real-reward")
    obs_dim = int(np.prod(env.observation_space.shape or ()))
    spec = SACSpec.from_box(obs_dim, env.action_space.low, env.action_space.high, cfg.sac)  # type: ignore[attr-defined]
    scale, centre, _ = spec.box()
    rows = []
    snapshots = sorted(folder.glob("actor-*.npz"), key=lambda p: int(re.findall(r"\d+", p.stem)[0]))
    for path in snapshots:
        tree = nest(dict(np.load(path)))
        actor = {"params": tree["actor"]["params"]}
        critics = tree["critic"]
        q_minus_g, returns, qs, gs = [], [], [], []
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=10_000 + episode)
            states, rewards, done = [], [], False
            while not done:
                mean, _ = spec.actor.apply(actor, jnp.asarray(obs[None], jnp.float32))
                act = np.asarray(jnp.tanh(mean) * scale + centre)[0]
                states.append((obs, act))
                obs, reward, terminated, truncated, _ = env.step(act)
                rewards.append(float(reward))
                done = terminated or truncated
            discounted = np.zeros(len(rewards))
            running = 0.0
            for t in reversed(range(len(rewards))):
                running = rewards[t] + args.gamma * running
                discounted[t] = running
            x = jnp.asarray(np.stack([np.concatenate([o, a]) for o, a in states]), jnp.float32)
            q = np.asarray(spec.critic.apply(critics, x, train=False)[..., 0].min(0))
            # A truncated episode's tail is cut short: compare its first 500 steps only.
            keep = slice(0, min(len(q), 500)) if truncated else slice(None)
            q_minus_g.append(float((q[keep] - discounted[keep]).mean()))
            qs.append(float(q[keep].mean()))
            gs.append(float(discounted[keep].mean()))
            returns.append(sum(rewards))
        row = {
            "step": int(re.findall(r"\d+", path.stem)[0]),
            "return": float(np.mean(returns)),
            "q": float(np.mean(qs)),
            "g": float(np.mean(gs)),
            "q_minus_g": float(np.mean(q_minus_g)),
        }
        rows.append(row)
        print({k: round(v, 1) for k, v in row.items()}, flush=True)
        save(f"eval_collapse/{args.name}-critic", {"args": vars(args), "rows": rows})


if __name__ == "__main__":
    main()
