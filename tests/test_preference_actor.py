"""The eq. 8 actor term: toward preferred behaviour, away from non-preferred actions."""

from __future__ import annotations

import numpy as np
import torch

from gapref.sac import Actor, PreferenceBatch, preference_actor_loss

PREFERRED, NON_PREFERRED = -0.5, 0.8


class QuadraticCritic:
    """Q(s, a) = -(a - PREFERRED)^2: the soft value favours the preferred action."""

    def detached_forward(self, x: torch.Tensor) -> torch.Tensor:
        return (-((x[:, -1:] - PREFERRED) ** 2)).unsqueeze(0)


def toy() -> tuple[Actor, PreferenceBatch]:
    torch.manual_seed(0)
    actor = Actor(1, 1, (16,), np.array([-1.0]), np.array([1.0]))
    obs = torch.ones(64, 1)
    return actor, PreferenceBatch(obs, obs, torch.full((64, 1), NON_PREFERRED))


def mean_action(actor: Actor) -> float:
    return float(actor.deterministic(torch.ones(1, 1)))


class ZeroCritic:
    """Q = 0: only the away term moves the policy."""

    def detached_forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.zeros(1, x.shape[0], 1)


def test_away_term_lowers_the_likelihood_of_non_preferred_actions() -> None:
    actor, pref = toy()
    start = mean_action(actor)
    # A non-preferred action close to what the policy does now: likely, above the floor.
    near = PreferenceBatch(
        pref.preferred_obs, pref.nonpreferred_obs, torch.full((64, 1), start + 0.1)
    )
    with torch.no_grad():
        before = float(actor.log_prob(near.nonpreferred_obs, near.nonpreferred_act).mean())
    opt = torch.optim.SGD(actor.parameters(), lr=0.01)
    for _ in range(30):
        loss, _ = preference_actor_loss(
            actor,
            ZeroCritic(),
            near,
            torch.tensor(0.0),  # type: ignore[arg-type]
            log_prob_floor=-3.0,
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(actor.log_prob(near.nonpreferred_obs, near.nonpreferred_act).mean())
    assert before > -3.0 and after < before
    assert mean_action(actor) < start  # moved away from start + 0.1


def test_gradient_signs_of_the_whole_term() -> None:
    """One descent step moves the policy toward the preferred action, away from the other."""
    actor, pref = toy()
    start = mean_action(actor)
    opt = torch.optim.SGD(actor.parameters(), lr=0.02)
    for _ in range(100):
        loss, _ = preference_actor_loss(
            actor,
            QuadraticCritic(),
            pref,
            torch.tensor(0.01),  # type: ignore[arg-type]
            log_prob_floor=-3.0,
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    end = mean_action(actor)
    assert abs(end - PREFERRED) < abs(start - PREFERRED)
    assert abs(end - NON_PREFERRED) > abs(start - NON_PREFERRED)
    assert abs(end - PREFERRED) < 0.2


def test_the_literal_eq8_term_would_raise_the_non_preferred_likelihood() -> None:
    """Why we do not implement eq. 8 as printed: maximising its D_np term,
    −log(exp(r^ME)/π) = log π − r^ME, makes the non-preferred action *more* likely."""
    actor, pref = toy()
    with torch.no_grad():
        before = float(actor.log_prob(pref.nonpreferred_obs, pref.nonpreferred_act).mean())
    opt = torch.optim.SGD(actor.parameters(), lr=0.01)
    for _ in range(10):
        log_pi = actor.log_prob(pref.nonpreferred_obs, pref.nonpreferred_act)
        literal_objective = (log_pi - 0.0).mean()  # r^ME's r̂ has no θ-gradient
        opt.zero_grad()
        (-literal_objective).backward()  # gradient ascent on L(θ)
        opt.step()
    with torch.no_grad():
        after = float(actor.log_prob(pref.nonpreferred_obs, pref.nonpreferred_act).mean())
    assert after > before


def test_floor_stops_the_push() -> None:
    actor, pref = toy()
    far = PreferenceBatch(pref.preferred_obs, pref.nonpreferred_obs, torch.full((64, 1), -0.999))
    loss, metrics = preference_actor_loss(
        actor,
        QuadraticCritic(),
        far,
        torch.tensor(0.1),  # type: ignore[arg-type]
        log_prob_floor=10.0,
    )
    # Every log-density is below a floor of 10: the away term is constant, no gradient.
    assert float(metrics["pref_away_log_prob"]) == 10.0
    assert torch.isfinite(loss)
