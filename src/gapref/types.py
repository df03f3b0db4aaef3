"""Data that moves between gapref's parts: frozen dataclasses with their array shapes.

H is the segment length (steps), O the observation size, A the action size and S the size of
MuJoCo's saved state (nq + nv, ``qpos`` then ``qvel``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Where a label came from. A person on the web page is ``human``; the scripted stand-in for
#: one is ``simulated_human``; ``oracle`` reads the true reward; ``discriminator`` is the
#: paper's C2 network answering in the person's place.
LABEL_SOURCES = ("human", "simulated_human", "oracle", "discriminator")

#: Sources whose labels cost a person's (or a simulated person's) time.
HUMAN_SOURCES = frozenset({"human", "simulated_human"})


@dataclass(frozen=True)
class Segment:
    """H consecutive steps of one episode of one env copy.

    Attributes:
        obs: ``[H, O]`` float32 observations the learner saw.
        act: ``[H, A]`` float32 actions taken.
        true_reward: ``[H]`` float32 true env reward. Read by the oracle teacher and for
            evaluation only; the learner never trains on it.
        sim_state: ``[H, S]`` float64 MuJoCo ``qpos`` then ``qvel`` before each step, so that
            the segment can be re-rendered as a clip later.
        start_step: global env step (over all copies) at which the segment's first step was
            taken.
        env_index: which copy of the vector env produced it.
    """

    obs: np.ndarray
    act: np.ndarray
    true_reward: np.ndarray
    sim_state: np.ndarray
    start_step: int = 0
    env_index: int = 0

    @property
    def length(self) -> int:
        return int(self.obs.shape[0])

    @property
    def true_return(self) -> float:
        return float(self.true_reward.sum())


@dataclass(frozen=True)
class Label:
    """One answer to a query "is the first segment better than the second?".

    Attributes:
        p: probability that the first segment is preferred: 1.0, 0.0, 0.5 for "equal", any
            value in [0, 1] for a soft (discriminator) label, or ``None`` for "can't compare"
            (stored because it cost time, never trained on).
        source: one of :data:`LABEL_SOURCES`.
        seconds: time the answer took (measured on the web page, nominal for a simulated
            human, 0 for machine sources).
        labeler: who answered (a person's name on the web page; empty for machines).
    """

    p: float | None
    source: str
    seconds: float = 0.0
    labeler: str = ""


@dataclass(frozen=True)
class LabeledPairs:
    """Training data for preference models, read from the store.

    Attributes:
        obs1, obs2: ``[N, H, O]`` float32.
        act1, act2: ``[N, H, A]`` float32.
        p: ``[N]`` float32 probability that the first segment is preferred.
        sources: ``[N]`` source names (see :data:`LABEL_SOURCES`).
        query_ids: ``[N]`` int64 ids of the queries in the store.
    """

    obs1: np.ndarray
    act1: np.ndarray
    obs2: np.ndarray
    act2: np.ndarray
    p: np.ndarray
    sources: np.ndarray
    query_ids: np.ndarray

    def __len__(self) -> int:
        return int(self.p.shape[0])

    def newest(self, n: int) -> LabeledPairs:
        """The last ``n`` pairs (the store orders them by when they were answered)."""
        return LabeledPairs(
            *(
                getattr(self, f)[-n:]
                for f in ("obs1", "act1", "obs2", "act2", "p", "sources", "query_ids")
            )
        )


def oracle_agreement(pairs: list[tuple[Segment, Segment]], predicts_first: np.ndarray) -> float:
    """Share of pairs whose predicted winner (``predicts_first`` ``[N]`` bool) is the one with
    the higher true return; true-return ties are left out (NaN if all are ties).

    Evaluation only: the oracle's answers never feed training.
    """
    true_diff = np.array([a.true_return - b.true_return for a, b in pairs])
    decided = true_diff != 0
    if not decided.any():
        return float("nan")
    return float(np.mean(predicts_first[decided] == (true_diff[decided] > 0)))
