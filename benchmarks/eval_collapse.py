"""Why does the deterministic policy fall while the same policy's exploring episodes run?

    python eval_collapse.py --env Hopper-v5 --seed 1 --steps 60000 --every 2000 [--extra k=v ...]

Trains real-reward with ``gapref.train.run`` (the loop every run uses) and, at every
evaluation (every ``--every`` env steps), measures beside the usual deterministic return:

- the stochastic policy's return on the same starts;
- on the states the deterministic policy visits: the pre-tanh mean's size, the policy's
  std, and how many action dimensions the squashed mean holds near the box's edge;
- Q(s, mean action) against E[Q(s, a ~ pi)] under the critics' running statistics (what the
  actor climbs), and the same under the training mode's batch statistics on a replay
  minibatch (what the critics were fitted in);
- the actor's parameters, saved so that a collapsed snapshot can be replayed.

Writes ``results/eval_collapse/<env>-s<seed>[-tag].json`` (one row per evaluation) and
``/tmp/eval_collapse/<env>-s<seed>[-tag]/actor-<step>.npz``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from _common import save

from gapref.jaxsetup import configure_jax


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--every", type=int, default=2_000)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--tag", default="")
    parser.add_argument("--extra", nargs="*", default=[], help="train settings, key=value")
    args = parser.parse_args()
    configure_jax(threads=1)

    import jax
    import jax.numpy as jnp

    import gapref.train as train_module
    from gapref.config import train_config
    from gapref.experiments.reproduce import parse_extra
    from gapref.rl.buffers import sample_batch
    from gapref.rl.losses import q_values
    from gapref.rl.policy import pre_tanh_gaussian
    from gapref.validate import validate_train

    name = f"{args.env}-s{args.seed}" + (f"-{args.tag}" if args.tag else "")
    params_dir = Path("/tmp/eval_collapse") / name
    params_dir.mkdir(parents=True, exist_ok=True)
    out = Path("/tmp/eval_collapse_runs") / name
    cfg = train_config(
        env=args.env,
        method="real-reward",
        steps=args.steps,
        seed=args.seed,
        out=out,
        eval_every=args.every,
        eval_episodes=args.episodes,
        checkpoint_every=10**9,
        progress=False,
        **parse_extra(args.extra),
    )
    validate_train(cfg)
    captured: dict[str, Any] = {}
    original_build, original_evaluate = train_module.build, train_module.evaluate

    def build(*a: Any, **k: Any) -> Any:
        captured["parts"] = original_build(*a, **k)
        return captured["parts"]

    rows: list[dict[str, float]] = []

    def evaluate(sac: Any, env: Any, episodes: int, seed: int, **k: Any) -> dict[str, float]:
        trajectories: list[dict[str, np.ndarray]] = []
        result = original_evaluate(sac, env, episodes, seed, trajectories=trajectories, **k)
        parts = captured["parts"]
        step = int(parts.buffer.env_steps)
        spec, state = sac.spec, sac.state
        obs = jnp.asarray(np.concatenate([t["obs"] for t in trajectories]))
        mean, log_std = pre_tanh_gaussian(spec, state.actor_params, obs)
        det = jnp.tanh(mean)
        critics = state.critic_params | state.critic_stats
        q_det = q_values(spec, critics, obs, det).min(0)
        key = jax.random.key(step)
        eps = jax.random.normal(key, (16, *mean.shape))
        sampled = jnp.tanh(mean + jnp.exp(log_std) * eps)
        q_sampled = jax.vmap(lambda a: q_values(spec, critics, obs, a).min(0))(sampled).mean(0)
        # The stochastic policy from the same starts.
        stochastic = []
        for i in range(3):
            o, _ = env.reset(seed=seed + i)
            total, done = 0.0, False
            while not done:
                o, r, term, trunc, _ = env.step(sac.act(o[None], deterministic=False)[0])
                total += float(r)
                done = term or trunc
            stochastic.append(total)
        # The critics on one replay minibatch: running statistics against the batch's own.
        batch = sample_batch(parts.buffer.learner, jax.random.key(step + 1), 256, 0, 1)
        x = jnp.concatenate([batch.obs, batch.act], -1)
        row = {
            "step": step,
            "det_return": result["eval/return_mean"],
            "det_length": result["eval/length_mean"],
            "stochastic_return": float(np.mean(stochastic)),
            "abs_mean": float(jnp.abs(mean).mean()),
            "std": float(jnp.exp(log_std).mean()),
            "saturated_share": float((jnp.abs(det) > 0.95).mean()),
            "q_det_minus_q_sampled": float((q_det - q_sampled).mean()),
            "first_steps_q_det_minus_sampled": float((q_det - q_sampled)[:20].mean()),
        }
        if spec.config.crossq:
            q_eval = spec.critic.apply(critics, x, train=False)[..., 0]
            q_train, _ = spec.critic.apply(critics, x, train=True, mutable=["batch_stats"])
            row["q_train_minus_eval_on_replay"] = float((q_train[..., 0] - q_eval).mean())
            row["q_train_eval_abs_gap"] = float(jnp.abs(q_train[..., 0] - q_eval).mean())
        rows.append(row)
        np.savez(
            params_dir / f"actor-{step}.npz",
            **{
                "/".join(str(getattr(p, "key", p)) for p in path): np.asarray(leaf)
                for path, leaf in jax.tree_util.tree_flatten_with_path(
                    {"actor": state.actor_params, "critic": critics}
                )[0]
            },
        )
        print({k: round(v, 3) for k, v in row.items()}, flush=True)
        save(f"eval_collapse/{name}", {"args": vars(args), "rows": rows})
        return result

    train_module.build, train_module.evaluate = build, evaluate
    train_module.run(cfg)


if __name__ == "__main__":
    main()
