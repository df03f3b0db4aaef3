"""SAC: the squashed-Gaussian log-density, the losses, and learning a known optimum."""

from __future__ import annotations

import numpy as np
import torch
from torch import distributions as D

from gapref.replay import ReplayBuffer
from gapref.sac import SAC, Actor, Batch, SACConfig, critic_loss


def test_log_prob_matches_torch_tanh_transformed_normal() -> None:
    torch.manual_seed(0)
    low, high = np.array([-2.0, -1.0]), np.array([2.0, 3.0])
    actor = Actor(4, 2, (16,), low, high)
    obs = torch.randn(64, 4)
    torch.manual_seed(1)
    act, log_prob = actor.sample(obs)
    mean, log_std = actor(obs)
    scale, bias = torch.tensor((high - low) / 2), torch.tensor((high + low) / 2)
    dist = D.TransformedDistribution(
        D.Normal(mean, log_std.exp()),
        [D.TanhTransform(cache_size=1), D.AffineTransform(bias.float(), scale.float())],
    )
    expected = dist.log_prob(act.clamp(low.min() + 1e-6, high.max() - 1e-6)).sum(-1)
    ok = (act.abs() < 0.999 * scale + bias.abs()).all(-1)  # away from tanh saturation
    assert ok.sum() > 32
    assert torch.allclose(log_prob[ok], expected[ok], atol=2e-3)
    assert ((act >= torch.tensor(low)) & (act <= torch.tensor(high))).all()


def _bandit_buffer(sac: SAC, n: int, rng: np.random.Generator) -> ReplayBuffer:
    buf = ReplayBuffer(n, 1, 1, 1, 1, torch.device("cpu"))
    for _ in range(n):
        a = rng.uniform(-1, 1, size=(1, 1)).astype(np.float32)
        r = -((a[:, 0] - 0.5) ** 2)
        buf.add(
            np.ones((1, 1)),
            a,
            r,
            r,
            np.ones(1, bool),
            np.ones((1, 1)),
            np.zeros((1, 1)),
            np.zeros(1, np.int64),
        )
    return buf


def test_critic_loss_falls_on_a_fixed_batch(rng: np.random.Generator) -> None:
    torch.manual_seed(0)
    sac = SAC(1, -np.ones(1), np.ones(1), SACConfig(critic_hidden=(32,)), torch.device("cpu"))
    buf = _bandit_buffer(sac, 512, rng)
    batch = buf.sample(256, torch.Generator().manual_seed(0))
    alpha = torch.tensor(0.1)
    first, _ = critic_loss(sac.critic, sac.target_critic, sac.actor, batch, alpha, 0.99)
    for _ in range(500):
        sac.update(batch)
    last, _ = critic_loss(sac.critic, sac.target_critic, sac.actor, batch, alpha, 0.99)
    assert float(last.detach()) < 0.25 * float(first.detach())


def test_sac_finds_the_optimum_of_a_one_step_bandit(rng: np.random.Generator) -> None:
    """Reward -(a - 0.5)^2, one step per episode: the optimal action is 0.5."""
    torch.manual_seed(0)
    cfg = SACConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=128, lr=3e-3)
    sac = SAC(1, -np.ones(1), np.ones(1), cfg, torch.device("cpu"))
    buf = ReplayBuffer(4000, 1, 1, 1, 1, torch.device("cpu"))
    gen = torch.Generator().manual_seed(0)
    obs = np.ones((1, 1), np.float32)
    for step in range(2500):
        a = rng.uniform(-1, 1, (1, 1)) if step < 200 else sac.act(obs)
        r = -((a[:, 0] - 0.5) ** 2)
        buf.add(obs, a, r, r, np.ones(1, bool), obs, np.zeros((1, 1)), np.zeros(1, np.int64))
        if step >= 200:
            metrics = sac.update(buf.sample(128, gen))
    best = float(sac.act(obs, deterministic=True)[0, 0])
    assert abs(best - 0.5) < 0.1, best
    # The temperature is tuned down as the policy concentrates on the optimum.
    assert float(metrics["alpha"]) < 0.5


def test_update_returns_finite_metrics(rng: np.random.Generator) -> None:
    sac = SAC(1, -np.ones(1), np.ones(1), SACConfig(), torch.device("cpu"))
    buf = _bandit_buffer(sac, 300, rng)
    metrics = sac.update(buf.sample(64, torch.Generator().manual_seed(0)))
    assert set(metrics) >= {"critic_loss", "actor_loss", "alpha", "entropy", "alpha_loss"}
    assert all(torch.isfinite(v) for v in metrics.values())
    assert isinstance(buf.sample(8, torch.Generator()), Batch)
