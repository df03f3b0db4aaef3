"""Who answers preference queries: the protocol every teacher follows, and what builds one.

A teacher answers queries already in the store (so a crash never loses the question) and
commits each answer to the store as it is given (so it never loses the answer): a script
labels and commits at once; the person on the labeling page answers one query at a time,
and the page commits. Teachers are picked by name from :data:`gapref.teachers.TEACHERS`;
adding one is a file and a line there.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from rich.console import Console

from gapref.store import PreferenceStore
from gapref.types import Label, Segment

Pair = tuple[Segment, Segment]


class Teacher(Protocol):
    """Answers stored queries; ``source`` is the store's name for its labels."""

    @property
    def source(self) -> str: ...

    def answer(self, query_ids: Sequence[int], pairs: Sequence[Pair]) -> list[Label]:
        """Answer the stored queries ``query_ids`` (whose segments are ``pairs``), committing
        each label to the store as it is given; the labels, in order."""
        ...


@dataclass(frozen=True)
class TeacherContext:
    """What a teacher may need to be built: the run's store and RNG, the env, the run folder,
    the console, a stop request, and the B-Pref knobs a script reads (None: its default)."""

    store: PreferenceStore
    rng: np.random.Generator
    env_id: str = ""
    run_dir: Path | None = None
    console: Console | None = None
    should_stop: Callable[[], bool] = lambda: False
    knobs: Mapping[str, float | None] = field(default_factory=dict)


TeacherFactory = Callable[[TeacherContext], Teacher]
