"""A person answers on the labeling page; the store is the queue between them and the trainer.

The trainer writes each query for the person as a pending ``human`` query and has its two
clips rendered when it is created (not before), in a process of its own (and the second clip
of a batch's first query in a helper beside it, so that the first pair plays sooner); it then
waits, with
a progress bar, until the person has answered them on the page (:mod:`gapref.web.app`), which
commits each answer to the store as it arrives, or, with ``--label-while-training``, trains
on and uses the answers at the next fit. Ctrl-C keeps every stored answer.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import queue
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from gapref.data.store import PreferenceStore
from gapref.errors import ConfigError
from gapref.rundir import RunDir
from gapref.teachers.base import ClipConfig, TeacherContext
from gapref.types import Label, Segment
from gapref.web.hosts import check_host


@dataclass(frozen=True)
class PageConfig:
    """The labeling page (--teacher web, and gapref label)."""

    task: str | None = None
    """The behaviour in words, shown on the labeling page (default: the env preset's)."""
    host: str = "127.0.0.1"
    """Address the labeling page binds (another than loopback needs --allow-remote)."""
    port: int = 8765
    """Port of the labeling page."""
    allow_remote: bool = False
    """Allow binding a non-loopback --host (every call still needs the run's token)."""
    second_opinions: float = 0.0
    """Share of the answered queries shown to a second person as well, in [0, 1], for the
    report's agreement between people; the first answer is the one trained on."""

    def check(self) -> None:
        """ConfigError (one sentence) for a setting out of range."""
        check_host(self.host, self.port, self.allow_remote)
        if not 0.0 <= self.second_opinions <= 1.0:
            raise ConfigError(
                f"--second-opinions {self.second_opinions} is not accepted; it must lie in "
                "[0, 1] (the share of answered queries shown to a second person)."
            )


class WebTeacher:
    """The person on the labeling page (source ``human``)."""

    source = "human"

    def __init__(
        self,
        env_id: str,
        run_dir: Path,
        store: PreferenceStore,
        console: Console | None = None,
        poll_seconds: float = 0.5,
        should_stop: Callable[[], bool] = lambda: False,
        clips: ClipConfig | None = None,
    ) -> None:
        self.env_id = env_id
        self.clips = clips or ClipConfig()
        self.run_dir = RunDir(run_dir)
        self.store = store
        self.console = console or Console(stderr=True)
        self.poll_seconds = poll_seconds
        self.should_stop = should_stop
        context = multiprocessing.get_context("spawn")  # no forked JAX or OpenGL state
        # The renderer's clips, in order, and the helper's: a batch's first right-hand clip.
        self._jobs: multiprocessing.Queue[RenderJob | None] = context.Queue()
        self._helper_jobs: multiprocessing.Queue[RenderJob | None] = context.Queue()
        self._errors: multiprocessing.Queue[str] = context.Queue()
        self._context = context
        self._workers: list[BaseProcess] = []
        self.render_error: str | None = None

    @classmethod
    def from_context(cls, ctx: TeacherContext) -> WebTeacher:
        """The registry's factory: needs the context's env and run folder."""
        if ctx.run_dir is None or not ctx.env_id:
            raise ValueError("the web teacher needs the run's folder and env to render clips")
        teacher = cls(
            ctx.env_id,
            ctx.run_dir,
            ctx.store,
            ctx.console,
            should_stop=ctx.should_stop,
            clips=ctx.clips,
        )
        teacher.start_renderer()  # warm (MuJoCo and OpenGL set up) by the first round
        return teacher

    def answer(
        self, query_ids: Sequence[int], pairs: Sequence[tuple[Segment, Segment]]
    ) -> list[Label]:
        """Render the queries' clips (in the background, in order) and wait until the person
        has answered every one on the page, which commits each answer as it arrives."""
        self.render(query_ids, pairs)
        return self.wait(query_ids, round=self.store.num_rounds())

    def ask(self, query_ids: Sequence[int], pairs: Sequence[tuple[Segment, Segment]]) -> None:
        """Show the queries on the page without waiting: their clips render in the background
        and the person's answers are committed as they come (``--label-while-training``)."""
        self.render(query_ids, pairs)

    def render(self, query_ids: Sequence[int], pairs: Sequence[tuple[Segment, Segment]]) -> None:
        """Queue both clips of each query for rendering, in order, in a process of its own.

        The person can answer the first query while the next ones render (the page waits for
        a query's clips to exist). Clips go to ``RUN/clips/<id>_a.mp4`` and ``<id>_b.mp4``.
        The renderer runs on a core of its own where there are two or more, so software
        OpenGL does not take the learner's; only the first query's right-hand clip goes to a
        helper on the other core, so that the first pair of a round is ready in the time of
        one clip rather than two (~0.4 s of the learner's core a batch).
        """
        self.start_renderer()
        first = True
        for query_id, (left, right) in zip(query_ids, pairs, strict=True):
            missing = [
                (side, segment)
                for side, segment in (("a", left), ("b", right))
                if not self.run_dir.clip(query_id, side).exists()
            ]
            for side, segment in missing:
                helper = first and side == "b" and len(missing) == 2
                (self._helper_jobs if helper else self._jobs).put((query_id, side, segment))
            first = first and not missing

    def start_renderer(self) -> None:
        """Start the renderer processes now (if they are not running), so that they have set
        up MuJoCo and OpenGL before the first query: the first pair of a round plays sooner."""
        self.run_dir.clips.mkdir(parents=True, exist_ok=True)
        if not self._workers:
            for jobs, core, name in (
                (self._jobs, -1, "gapref-clips"),
                (self._helper_jobs, 0, "gapref-clips-helper"),
            ):
                worker = self._context.Process(
                    target=render_clips,
                    args=(self.env_id, self.run_dir.path, jobs, self._errors, os.getpid()),
                    kwargs={"config": self.clips, "core": core},
                    daemon=True,  # gone with the trainer
                    name=name,
                )
                worker.start()
                self._workers.append(worker)

    def close(self) -> None:
        """Stop the renderers after the clips already queued (also done at the trainer's
        exit)."""
        for jobs in (self._jobs, self._helper_jobs):
            jobs.put(None)
        for worker in self._workers:
            worker.join(timeout=30)
        self._workers = []

    def _check_renderer(self) -> None:
        with contextlib.suppress(queue.Empty):
            self.render_error = self._errors.get_nowait()
        for worker in self._workers:
            if self.render_error is None and not worker.is_alive():
                self.render_error = f"the renderer process stopped (exit code {worker.exitcode})"
        if self.render_error is not None:
            raise RuntimeError(
                f"clips for the labeling page could not be rendered: {self.render_error}"
            )

    def wait(self, query_ids: Sequence[int], **status: object) -> list[Label]:
        """Block until the person has answered every query; their labels, in order."""
        total = len(query_ids)
        columns = [
            TextColumn("[bold]waiting for labels"),
            BarColumn(),
            TextColumn("{task.completed}/{task.total} answers"),
            TimeElapsedColumn(),
        ]
        with Progress(*columns, console=self.console, transient=True) as progress:
            task = progress.add_task("labels", total=total)
            while True:
                answered = self.store.active_labels(query_ids)
                self.run_dir.write_status(
                    phase="waiting for labels", needed=total - len(answered), **status
                )
                progress.update(task, completed=len(answered))
                if len(answered) == total:
                    break
                if self.should_stop():
                    raise KeyboardInterrupt
                self._check_renderer()
                time.sleep(self.poll_seconds)
        self.run_dir.write_status(phase="training", needed=0, **status)
        return [answered[q] for q in query_ids]


RenderJob = tuple[int, str, Segment]
"""A query's id, the clip's side (``"a"``, left, or ``"b"``) and its segment, for a renderer."""


def render_clips(
    env_id: str,
    run_dir: Path,
    jobs: multiprocessing.Queue[RenderJob | None],
    errors: multiprocessing.Queue[str],
    parent: int,
    config: ClipConfig | None = None,
    core: int = -1,
) -> None:
    """A renderer process: each queued clip, in order, until ``None``.

    Pinned to core ``core`` of those it may use where there are two or more (the last, -1,
    for the renderer; the learner takes the first); an error is sent back as one line, for
    :meth:`WebTeacher.wait` to raise. It ends with the trainer, however the trainer ends (a
    daemon process is not reaped after ``kill -9``).
    """
    # ``parent`` is the trainer's pid, passed in: read here, it could already be init's.
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) > 1:
        os.sched_setaffinity(0, {cores[core]})
    from gapref.render import ClipRenderer

    clips = RunDir(run_dir)
    try:
        # No anti-aliasing: 2.4x faster clips (benchmarks/clip_render.py), a person at
        # 320x240 hardly sees the difference.
        config = config or ClipConfig()
        with ClipRenderer(
            env_id,
            multisamples=0,
            max_fps=config.clip_fps,
            shadows=config.clip_shadows,
            reflections=config.clip_reflections,
        ) as renderer:
            while True:
                try:
                    job = jobs.get(timeout=1.0)
                except queue.Empty:
                    if os.getppid() != parent:
                        return  # the trainer is gone (killed, even with -9): so is its page
                    continue
                if job is None:
                    return
                query_id, side, segment = job
                renderer.write_mp4(segment, clips.clip(query_id, side))
    except BaseException as err:  # noqa: BLE001  # any failure ends the process: say why
        errors.put(f"{type(err).__name__}: {err}")
