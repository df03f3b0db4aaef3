"""A person on the page labels while training goes on (--label-while-training): their answers
reach the next fit, and the loop waits only when the person is a whole round behind."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gapref.config import train_config
from gapref.data.segments import UniformSelector
from gapref.data.store import PreferenceStore
from gapref.feedback import FeedbackLoop
from gapref.preference.reward_model import RewardModel
from gapref.teachers import OracleTeacher
from gapref.teachers.base import DeferringTeacher
from gapref.types import Label, Segment
from test_router import toy_buffer

Pair = tuple[Segment, Segment]


class PagePerson:
    """The page's person, scripted: sees the queries when asked; answers them (from the true
    return) only when the loop waits, or when the test says so."""

    source = "human"

    def __init__(self, store: PreferenceStore) -> None:
        self.store, self.asked, self.waited = store, [], []  # type: ignore[var-annotated]
        self.pairs: dict[int, Pair] = {}

    blocking = False
    """Whether the loop is expected to wait on every round (--no-label-while-training)."""

    def answer(self, query_ids: Sequence[int], pairs: Sequence[Pair]) -> list[Label]:
        assert self.blocking, "with --label-while-training a round never waits on its own asks"
        self.pairs.update(zip(query_ids, pairs, strict=True))
        return self.give(query_ids)

    def ask(self, query_ids: Sequence[int], pairs: Sequence[Pair]) -> None:
        self.asked.append(list(query_ids))
        self.pairs.update(zip(query_ids, pairs, strict=True))

    def give(self, query_ids: Sequence[int]) -> list[Label]:
        oracle = OracleTeacher(source="human", seconds_per_label=3.0)
        labels = oracle.label([self.pairs[q] for q in query_ids], np.random.default_rng(0))
        for query_id, label in zip(query_ids, labels, strict=True):
            self.store.answer(query_id, label)
        return labels

    def wait(self, query_ids: Sequence[int], **status: object) -> list[Label]:
        self.waited.append(list(query_ids))
        return self.give(query_ids)

    def close(self) -> None:
        pass


def make_loop(tmp_path: Path, **flags: object) -> tuple[FeedbackLoop, PagePerson]:
    cfg = train_config(
        method="human-175",
        teacher="web",
        labels_initial=10,
        labels_per_round=5,
        feedback_every=1,
        segment_length=10,
        query_window=3000,
        learning_starts=0,
        reward_ensemble=2,
        reward_hidden=(32, 32),
        reward_epochs=5,
        out=tmp_path,
        **flags,
    )
    store = PreferenceStore(tmp_path / "prefs.sqlite")
    person = PagePerson(store)
    rng = np.random.default_rng(0)
    loop = FeedbackLoop(
        config=cfg.feedback,
        learning_starts=0,
        buffer=toy_buffer(rng),
        store=store,
        teacher=person,
        selector=UniformSelector(),
        reward_model=RewardModel(3, 1, config=cfg.reward),
        rng=rng,
        run_dir=tmp_path,
    )
    return loop, person


def test_answers_given_mid_round_reach_the_next_fit(tmp_path: Path) -> None:
    loop, person = make_loop(tmp_path)
    assert isinstance(person, DeferringTeacher) and loop.deferred
    first = loop.run_round()  # the first round waits: there is nothing to fit before it
    assert person.waited == person.asked and first["reward/num_labels"] == 10
    second = loop.run_round()  # asks 5 and trains on: the fit has the first 10 only
    assert len(person.asked[-1]) == 5 and len(person.waited) == 1
    assert second["reward/num_labels"] == 10
    person.give(person.asked[-1][:3])  # the person answers 3 while training goes on
    third = loop.run_round()
    # Behind by 2 of round 2: those are waited for before round 3 asks; the 3 given
    # mid-round and the 2 waited for are in this fit.
    assert person.waited[-1] == person.asked[1][3:]
    assert third["reward/num_labels"] == 15 and loop.labels_used == 20


def test_no_label_while_training_waits_for_every_round(tmp_path: Path) -> None:
    loop, person = make_loop(tmp_path, label_while_training=False)
    assert not loop.deferred
    person.blocking = True
    for _ in range(2):
        loop.run_round()
    assert person.asked == [] and loop.store.label_counts()["human"] == 15


def test_a_renderer_that_fails_is_one_sentence_not_a_hang(tmp_path: Path) -> None:
    """The clips render in a process of their own; if it fails, waiting for the person
    raises its reason instead of waiting for ever."""
    import pytest

    from gapref.teachers import WebTeacher

    rng = np.random.default_rng(0)
    seg = Segment(*(rng.normal(size=(4, 3)).astype(np.float32) for _ in range(2)),
                  np.zeros(4, np.float32), np.zeros((4, 3)))  # fmt: skip
    with PreferenceStore(tmp_path / "prefs.sqlite") as store:
        ids = store.add_segments([seg, seg])
        query = store.add_query(ids[0], ids[1], round=0)
        teacher = WebTeacher("NoSuchEnv-v0", tmp_path, store, poll_seconds=0.05)
        teacher.ask([query], [(seg, seg)])
        with pytest.raises(RuntimeError, match="could not be rendered: .*NoSuchEnv"):
            teacher.wait([query])
        teacher.close()


def test_the_renderer_ends_when_the_trainer_is_killed(tmp_path: Path) -> None:
    """kill -9 of the trainer leaves no renderer process behind (the renderer, its helper)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = f"""
import time, numpy as np
from pathlib import Path
from gapref.envs import make_env, sim_state
from gapref.data.store import PreferenceStore
from gapref.teachers import WebTeacher
from gapref.types import Segment
env = make_env("Hopper-v5"); env.reset(seed=0)
state = np.stack([sim_state(env)] * 3)
seg = Segment(np.zeros((3, 11), np.float32), np.zeros((3, 3), np.float32),
              np.zeros(3, np.float32), state)
store = PreferenceStore(Path({str(tmp_path)!r}) / "prefs.sqlite")
ids = store.add_segments([seg, seg]); query = store.add_query(ids[0], ids[1], round=0)
teacher = WebTeacher("Hopper-v5", Path({str(tmp_path)!r}), store)
teacher.ask([query], [(seg, seg)])
print(" ".join(str(w.pid) for w in teacher._workers), flush=True)
time.sleep(600)
"""
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    renderers = [int(pid) for pid in proc.stdout.readline().split()]
    assert len(renderers) == 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
            # A zombie is gone too: its parent (now init) reaps it.
            with open(f"/proc/{pid}/stat") as stat:
                return stat.read().split()[2] != "Z"
        except (ProcessLookupError, FileNotFoundError):
            return False

    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if not any(alive(pid) for pid in renderers):
            return
        time.sleep(0.2)
    for pid in renderers:
        if alive(pid):
            os.kill(pid, signal.SIGKILL)
    raise AssertionError("the renderer outlived the killed trainer by 30 s")
