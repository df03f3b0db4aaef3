"""Data that moves between gapref's parts: frozen dataclasses with their array shapes.

H is the segment length (steps), O the observation size, A the action size and S the size of
MuJoCo's saved state (nq + nv, ``qpos`` then ``qvel``).
"""

from __future__ import annotations

import datetime
import math
import numbers
from collections.abc import Sequence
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


Pair = tuple[Segment, Segment]
"""Two segments a teacher compares: (first, second)."""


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

    @classmethod
    def empty(cls) -> LabeledPairs:
        """No pairs (every array of length 0)."""
        none = np.zeros((0, 0, 0), dtype=np.float32)
        return cls(none, none, none.copy(), none.copy(), np.zeros(0, np.float32),
                   np.array([], dtype=str), np.zeros(0, np.int64))  # fmt: skip

    @classmethod
    def from_labels(
        cls, pairs: Sequence[tuple[Segment, Segment]], labels: Sequence[Label]
    ) -> LabeledPairs:
        """Training data from ``pairs`` and their ``labels`` (decided ones: p not None),
        numbered 0, 1, ... as query ids; for experiments outside a run's store."""
        return cls(
            obs1=np.stack([a.obs for a, _ in pairs]),
            act1=np.stack([a.act for a, _ in pairs]),
            obs2=np.stack([b.obs for _, b in pairs]),
            act2=np.stack([b.act for _, b in pairs]),
            p=np.array([label.p for label in labels], np.float32),
            sources=np.array([label.source for label in labels]),
            query_ids=np.arange(len(pairs)),
        )

    def take(self, idx: np.ndarray | slice) -> LabeledPairs:
        """The pairs at the indices (or slice) ``idx``, in that order."""
        return LabeledPairs(
            *(
                getattr(self, f)[idx]
                for f in ("obs1", "act1", "obs2", "act2", "p", "sources", "query_ids")
            )
        )

    def newest(self, n: int) -> LabeledPairs:
        """The last ``n`` pairs (the store orders them by when they were answered)."""
        return self.take(slice(-n, None))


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


MAX_LABELER_CHARS = 100
"""The longest name a person may give on the labeling page."""


def check_choice(name: str, value: object, accepted: Sequence[str]) -> None:
    if value not in accepted:
        raise ValueError(f"{name} {value!r} is not one of the accepted values {list(accepted)}.")


def _is_finite_number(value: object) -> bool:
    # bool is an int subclass, but True as a probability is a caller's mistake.
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def check_label(label: Label) -> None:
    """Raise ValueError naming the first bad field of ``label``, before anything is written."""
    p = label.p
    if p is not None and not (_is_finite_number(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"label p {p!r} is not accepted; pass a number in [0, 1] or None.")
    check_choice("label source", label.source, LABEL_SOURCES)
    s = label.seconds
    if not (_is_finite_number(s) and s >= 0.0):
        raise ValueError(f"label seconds {s!r} is not accepted; pass a finite number >= 0.")
    if not isinstance(label.labeler, str) or len(label.labeler) > MAX_LABELER_CHARS:
        raise ValueError(
            f"label labeler {label.labeler!r} is not accepted; pass a string of at most "
            f"{MAX_LABELER_CHARS} characters."
        )


#: The columns of :meth:`PreferenceStore.label_history`, in order.
HISTORY_COLUMNS = (
    "label_id",
    "query_id",
    "round",
    "target",
    "seg1",
    "seg2",
    "p",
    "source",
    "seconds",
    "labeler",
    "active",
    "created",
    "created_utc",
)


def history_entry(row: tuple) -> dict[str, object]:
    """A label's history entry (the keys of :data:`HISTORY_COLUMNS`) from the store's row of
    its first 12 columns (the time as seconds since the epoch)."""
    created = float(row[11])
    utc = datetime.datetime.fromtimestamp(created, tz=datetime.UTC)
    values = (*row[:10], bool(row[10]), created, utc.isoformat(timespec="milliseconds"))
    return dict(zip(HISTORY_COLUMNS, values, strict=True))


@dataclass(frozen=True)
class Query:
    """One pair of segments to compare ("is ``seg1`` better than ``seg2``?").

    Attributes:
        id: the query's id in the store.
        seg1, seg2: ids of the two segments.
        round: the label round of the training loop that asked it.
        target: who should answer: ``"human"`` or ``"machine"``.
        status: ``"pending"`` or ``"answered"``.
    """

    id: int
    seg1: int
    seg2: int
    round: int
    target: str
    status: str

    @classmethod
    def from_row(cls, row: tuple) -> Query:
        """A query from a ``queries`` row (id, seg1, seg2, round, target, status)."""
        return cls(int(row[0]), int(row[1]), int(row[2]), int(row[3]), str(row[4]), str(row[5]))
