"""Scripted teachers that read the true reward: the B-Pref family (Lee et al. 2021).

The knobs keep B-Pref's names and meanings:

- ``beta`` (stochastic): P(first preferred) = sigmoid(beta * (R1 - R2)); ``inf`` answers
  deterministically for the segment with the higher return.
- ``gamma`` (myopic): step t of an H-step segment counts gamma^(H-1-t), so later steps weigh
  more.
- ``eps_mistake``: each answer is flipped with this probability.
- ``eps_skip``: a query is skipped ("can't compare") when both segments' returns are below
  eps_skip x the batch's mean absolute segment return.
- ``eps_equal``: the answer is "equal" (p = 0.5) when the returns differ by less than
  eps_equal x the batch's mean absolute segment return.

B-Pref scales the skip and equal thresholds by an average segment return; we take that average
over the batch being labeled, which needs no knowledge of the env's reward scale.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Protocol

import numpy as np

from gapref.data.store import PreferenceStore
from gapref.teachers.base import TeacherContext, TeacherFactory
from gapref.types import Label, Segment


class Script(Protocol):
    """Labels a batch of pairs from the true reward: one Label per pair (p None: skipped)."""

    @property
    def source(self) -> str: ...

    def label(
        self, pairs: Sequence[tuple[Segment, Segment]], rng: np.random.Generator
    ) -> list[Label]: ...


@dataclass(frozen=True)
class OracleTeacher:
    """Prefers the segment with the higher (discounted) true return, with B-Pref's noise."""

    beta: float = math.inf
    gamma: float = 1.0
    eps_mistake: float = 0.0
    eps_skip: float = 0.0
    eps_equal: float = 0.0
    seconds_per_label: float = 0.0
    source: str = "oracle"

    def returns(self, rewards: np.ndarray) -> np.ndarray:
        """Myopic returns of ``[N, H]`` rewards -> ``[N]``."""
        h = rewards.shape[-1]
        weights = self.gamma ** np.arange(h - 1, -1, -1, dtype=np.float64)
        return rewards.astype(np.float64) @ weights

    def label(
        self, pairs: Sequence[tuple[Segment, Segment]], rng: np.random.Generator
    ) -> list[Label]:
        if not pairs:
            return []
        r1 = self.returns(np.stack([a.true_reward for a, _ in pairs]))
        r2 = self.returns(np.stack([b.true_reward for _, b in pairs]))
        margin = float(np.mean(np.abs(np.concatenate([r1, r2])))) or 1.0
        diff = r1 - r2
        if math.isinf(self.beta):
            p = np.where(diff > 0, 1.0, np.where(diff < 0, 0.0, 0.5))
        else:
            prob_first = 1.0 / (1.0 + np.exp(-np.clip(self.beta * diff, -50, 50)))
            p = (rng.random(len(pairs)) < prob_first).astype(np.float64)
        flip = (rng.random(len(pairs)) < self.eps_mistake) & (p != 0.5)
        p = np.where(flip, 1.0 - p, p)
        p = np.where(np.abs(diff) < self.eps_equal * margin, 0.5, p)
        # eps_skip = 0 never skips (even when both segments earn negative returns).
        skipped = (self.eps_skip > 0) & (np.maximum(r1, r2) < self.eps_skip * margin)
        return [
            Label(p=None if skip else float(pi), source=self.source, seconds=self.seconds_per_label)
            for pi, skip in zip(p, skipped, strict=True)
        ]


def SimulatedHuman(  # noqa: N802 - a named configuration of OracleTeacher, read like a class
    beta: float = math.inf,
    gamma: float = 0.99,
    eps_mistake: float = 0.1,
    eps_skip: float = 0.0,
    eps_equal: float = 0.05,
    seconds_per_label: float = 5.0,
) -> OracleTeacher:
    """The stand-in for a person when none is at hand (the paper's human-175/345 rows).

    Defaults: 10% mistakes, as Christiano et al. (2017) assumed of their contractors; a slight
    myopia (gamma 0.99: the last steps of a clip weigh most, as B-Pref found of people); "equal"
    for near-identical clips; 5 s billed per label, the paper's nominal human time.
    """
    return OracleTeacher(
        beta=beta,
        gamma=gamma,
        eps_mistake=eps_mistake,
        eps_skip=eps_skip,
        eps_equal=eps_equal,
        seconds_per_label=seconds_per_label,
        source="simulated_human",
    )


SCRIPTS = {"oracle": OracleTeacher, "simulated_human": SimulatedHuman}


def make_script(name: str, **overrides: float | None) -> OracleTeacher:
    """A script by name (of :data:`SCRIPTS`) with the knobs that are not None overriding its
    defaults."""
    knobs = {k: v for k, v in overrides.items() if v is not None}
    return SCRIPTS[name](**knobs)  # type: ignore[operator]


@dataclass
class ScriptedTeacher:
    """A script as a :class:`~gapref.teachers.base.Teacher`: labels a batch at once and
    commits every label to the store."""

    script: Script
    store: PreferenceStore
    rng: np.random.Generator

    @property
    def source(self) -> str:
        return self.script.source

    def answer(
        self, query_ids: Sequence[int], pairs: Sequence[tuple[Segment, Segment]]
    ) -> list[Label]:
        labels = self.script.label(pairs, self.rng)
        for query_id, label in zip(query_ids, labels, strict=True):
            self.store.answer(query_id, label)
        return labels


def scripted(name: str) -> TeacherFactory:
    """The factory of a scripted teacher of :data:`SCRIPTS`, for the teacher registry."""

    def build(ctx: TeacherContext) -> ScriptedTeacher:
        return ScriptedTeacher(make_script(name, **asdict(ctx.knobs)), ctx.store, ctx.rng)

    return build
