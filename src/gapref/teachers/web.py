"""A person answers on the labeling page; the store is the queue between them and the trainer.

The trainer writes each query for the person as a pending ``human`` query, renders its two
clips when it is created (not before), and waits, with a progress bar, until the person has
answered them on the page (:mod:`gapref.web.app`), which commits each answer to the store as it
arrives. Answers arriving are used at once; Ctrl-C keeps every stored answer.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from gapref.store import PreferenceStore
from gapref.types import Label, Segment


def write_status(run_dir: Path, **status: object) -> None:
    """Tell the page what training is doing (``RUN/status.json``, replaced atomically)."""
    tmp = run_dir / ".status.json.tmp"
    tmp.write_text(json.dumps(status))
    os.replace(tmp, run_dir / "status.json")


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
    ) -> None:
        self.env_id = env_id
        self.run_dir = run_dir
        self.clips = run_dir / "clips"
        self.store = store
        self.console = console or Console(stderr=True)
        self.poll_seconds = poll_seconds
        self.should_stop = should_stop
        self._renderer = None

    def render(self, query_ids: Sequence[int], pairs: Sequence[tuple[Segment, Segment]]) -> None:
        """Render both clips of each query (``RUN/clips/<id>_a.mp4``, ``<id>_b.mp4``)."""
        if self._renderer is None:
            from gapref.render import ClipRenderer  # MuJoCo's GL context only when needed

            self._renderer = ClipRenderer(self.env_id)
        self.clips.mkdir(parents=True, exist_ok=True)
        for query_id, (first, second) in zip(query_ids, pairs, strict=True):
            if not (self.clips / f"{query_id}_b.mp4").exists():
                self._renderer.render_pair(first, second, self.clips, str(query_id))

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
                write_status(
                    self.run_dir, phase="waiting for labels", needed=total - len(answered), **status
                )
                progress.update(task, completed=len(answered))
                if len(answered) == total:
                    break
                if self.should_stop():
                    raise KeyboardInterrupt
                time.sleep(self.poll_seconds)
        write_status(self.run_dir, phase="training", needed=0, **status)
        return [answered[q] for q in query_ids]
