"""Who answers preference queries: the protocol every teacher follows, and what builds one.

A teacher answers queries already in the store (so a crash never loses the question) and
commits each answer to the store as it is given (so it never loses the answer): a script
labels and commits at once; the person on the labeling page answers one query at a time,
and the page commits. Teachers are picked by name from :data:`gapref.teachers.TEACHERS`;
adding one is a file and a line there.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, ClassVar, Protocol, runtime_checkable

import numpy as np
import tyro
from rich.console import Console

from gapref.checks import AT_LEAST_ZERO, FRACTION, Range
from gapref.data.store import PreferenceStore
from gapref.types import Label, Pair


class Teacher(Protocol):
    """Answers stored queries; ``source`` is the store's name for its labels."""

    @property
    def source(self) -> str: ...

    def answer(self, query_ids: Sequence[int], pairs: Sequence[Pair]) -> list[Label]:
        """Answer the stored queries ``query_ids`` (whose segments are ``pairs``), committing
        each label to the store as it is given; the labels, in order."""
        ...


@runtime_checkable
class DeferringTeacher(Protocol):
    """A teacher whose answers come later (a person on the page): the loop can ask now and
    wait only when it must (``--label-while-training``)."""

    def ask(self, query_ids: Sequence[int], pairs: Sequence[Pair]) -> None:
        """Put the stored queries ``query_ids`` before the teacher; return at once."""
        ...

    def wait(self, query_ids: Sequence[int], **status: object) -> list[Label]:
        """Block until every one of ``query_ids`` is answered; their labels, in order."""
        ...

    def close(self) -> None:
        """Finish the background work for the queries already asked (their clips)."""
        ...


@dataclass(frozen=True)
class ClipConfig:
    """The clips a person judges on the labeling page (--teacher web)."""

    clip_fps: float = 30.0
    """The most frames a second a clip shows, in real time (every k-th env step drawn):
    lower renders sooner, higher plays smoother (benchmarks/clip_render.py)."""
    clip_shadows: bool = False
    """Cast the lights' shadows in the clips (with software OpenGL a clip then takes ~1.6x
    as long)."""
    clip_reflections: bool = False
    """Mirror the robot in the floor in the clips (with software OpenGL a clip then takes
    ~1.5x as long)."""


@dataclass(frozen=True)
class TeacherKnobs:
    """The scripted teachers' B-Pref knobs (gapref.teachers.oracle); None: the teacher's own
    default (oracle: a perfect rational teacher; simulated_human: B-Pref's human-like one)."""

    beta: Annotated[float | None, tyro.conf.arg(name="teacher_beta")] = None
    """Rationality: P(first preferred) = sigmoid(beta * (R1 - R2)); inf is deterministic."""
    gamma: Annotated[float | None, tyro.conf.arg(name="teacher_gamma")] = None
    """Myopia: step t of H is weighted gamma^(H-1-t) (1.0: not myopic)."""
    eps_mistake: Annotated[float | None, tyro.conf.arg(name="teacher_eps_mistake")] = None
    """Probability of flipping an answer."""
    eps_skip: Annotated[float | None, tyro.conf.arg(name="teacher_eps_skip")] = None
    """Skip a query when both segments' returns are below eps_skip x the mean segment return."""
    eps_equal: Annotated[float | None, tyro.conf.arg(name="teacher_eps_equal")] = None
    """Answer 'equal' when the returns differ by less than eps_equal x the mean segment return."""
    seconds_per_label: float | None = None
    """Human time billed for each simulated-human label (paper: 5 s)."""

    RANGES: ClassVar[dict[str, Range]] = {
        "beta": Range(low=0.0, low_in=False, finite=False),  # inf: deterministic
        "gamma": Range(0.0, 1.0, low_in=False),
        "eps_mistake": Range(0.0, 1.0, hint="at 0.5 a person's answers say nothing"),
        "eps_skip": FRACTION,
        "eps_equal": FRACTION,
        "seconds_per_label": AT_LEAST_ZERO,
    }
    """What each number accepts (gapref.checks)."""


@dataclass(frozen=True)
class TeacherNeeds:
    """What a teacher needs of the run, declared beside it (:data:`gapref.teachers.NEEDS`)
    so that nothing outside ``teachers/`` asks which teacher it is."""

    page: bool = False
    """A person answers on the labeling page: the run serves it, renders clips and may ask
    second opinions; the clip flags and --second-opinions apply only then."""
    segment_seconds: float | None = None
    """Segments of about this much simulated time when --segment-length is not given (a
    person judges clips by their duration); None: the scripted teachers' 50 steps."""


@dataclass(frozen=True)
class TeacherContext:
    """What a teacher may need to be built: the run's store and RNG, the env, the run folder,
    the console, a stop request, the B-Pref knobs a script reads and the clips a person
    sees."""

    store: PreferenceStore
    rng: np.random.Generator
    env_id: str = ""
    run_dir: Path | None = None
    console: Console | None = None
    should_stop: Callable[[], bool] = lambda: False
    knobs: TeacherKnobs = field(default_factory=TeacherKnobs)
    clips: ClipConfig = field(default_factory=ClipConfig)


TeacherFactory = Callable[[TeacherContext], Teacher]
