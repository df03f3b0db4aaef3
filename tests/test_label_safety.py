"""nothing a person labels is lost, whoever opens the store and whenever a process dies.

Real processes throughout: a `gapref train --teacher web` whose page runs in its own thread,
a `gapref label` page in a second process, outside readers (Python's sqlite3, the sqlite3
shell) opening and closing the file between answers, and `kill -9` at the end.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

from procs import free_port

OUTSIDE_READER = """
import sqlite3, sys
path = sys.argv[1]
for uri in (f"file:{path}?mode=ro", f"file:{path}?mode=rw"):
    conn = sqlite3.connect(uri, uri=True)
    conn.execute("SELECT COUNT(*) FROM labels").fetchone()
    conn.close()
"""

WEB_FLAGS = [
    "--env",
    "Hopper-v5",
    "--method",
    "human-175",
    "--teacher",
    "web",
    "--steps",
    "4000",
    "--num-envs",
    "2",
    "--learning-starts",
    "200",
    "--labels-initial",
    "4",
    "--labels-per-round",
    "3",
    "--feedback-every",
    "200",
    "--segment-length",
    "10",
    "--eval-every",
    "4000",
    "--eval-episodes",
    "1",
    "--checkpoint-every",
    "200",
    "--nets",
    "tiny",
    "--no-progress",
]


def read_from_outside(db: Path) -> None:
    """Open the store from other processes, read-only and read-write, and close it again."""
    reader = subprocess.run([sys.executable, "-c", OUTSIDE_READER, str(db)], capture_output=True)
    assert reader.returncode == 0, reader.stderr
    if shutil.which("sqlite3"):
        shell = subprocess.run(
            ["sqlite3", str(db), "select count(*) from labels;"], capture_output=True
        )
        assert shell.returncode == 0, shell.stderr


def gapref(*args: str) -> subprocess.Popen[str]:
    """A real ``gapref`` process, its output readable line by line."""
    return subprocess.Popen(
        [sys.executable, "-m", "gapref.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def page_url(proc: subprocess.Popen[str]) -> tuple[str, str]:
    """The base URL and token a gapref process printed ("Label at http://.../?token=...")."""
    assert proc.stdout is not None
    for line in proc.stdout:
        if match := re.search(r"Label at (http://[^/\s]+)/\?token=(\S+)", line):
            return match.group(1), match.group(2)
    raise AssertionError("the URL of the labeling page was not printed")


class Person:
    """One labeler answering every pending query on a page, remembering what was acknowledged.

    ``acked`` maps (query id, seconds) of each acknowledged answer to whether it should still
    be active; the seconds are unique per answer, so each answer can be found in the file.
    """

    def __init__(self, name: str, pages: list[tuple[str, str]], offset: float) -> None:
        self.name, self.pages = name, pages
        self.acked: dict[tuple[int, float], bool] = {}
        self.undone = 0
        self._count = 0
        self._offset = offset

    def step(self) -> bool:
        """Answer one pending query on the next page; with none pending, undo and re-answer
        the last one (a write while the trainer trains or refits). True if anything was written.
        """
        base, token = self.pages[self._count % len(self.pages)]
        headers = {"X-Gapref-Token": token}
        # As the page does, the person asks by name: each is leased a query of their own, so
        # two people do not race for one (whoever lost every race would write nothing).
        nxt = httpx.get(
            f"{base}/api/next", headers=headers, params={"labeler": self.name}, timeout=30
        ).json()
        query_id = nxt["query_id"]
        if query_id is None:
            mine = [q for (q, _), active in self.acked.items() if active]
            if not mine:
                return False
            query_id = mine[-1]
            reply = httpx.post(
                f"{base}/api/undo",
                headers=headers,
                timeout=30,
                json={"query_id": query_id, "labeler": self.name},
            )
            if reply.status_code != 200:
                return False
            self.undone += 1
            for key in self.acked:
                if key[0] == query_id:
                    self.acked[key] = False
        self._count += 1
        seconds = round(self._offset + self._count * 0.001, 3)
        reply = httpx.post(
            f"{base}/api/answer",
            headers=headers,
            timeout=30,
            json={"query_id": query_id, "choice": "left", "seconds": seconds, "labeler": self.name},
        )
        if reply.status_code == 200:
            self.acked[(query_id, seconds)] = True
            return True
        assert reply.status_code == 409, reply.text  # someone else answered it first
        return False


def assert_every_ack_is_in_the_file(db: Path, people: list[Person]) -> None:
    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT query_id, seconds, labeler, active FROM labels").fetchall()
        twice = conn.execute(
            "SELECT COUNT(*) FROM (SELECT query_id FROM labels WHERE active = 1"
            " GROUP BY query_id HAVING COUNT(*) > 1)"
        ).fetchone()[0]
    found = {(int(q), round(float(s), 3)): (who, bool(active)) for q, s, who, active in rows}
    for person in people:
        for key, active in person.acked.items():
            assert key in found, f"acknowledged answer {key} of {person.name} is not in {db}"
            assert found[key] == (person.name, active), key
    assert twice == 0


def test_outside_readers_a_second_page_and_kill_9_lose_no_answer(tmp_path: Path) -> None:
    run, db = tmp_path / "web", tmp_path / "web" / "prefs.sqlite"
    trainer = gapref("train", *WEB_FLAGS, "--port", str(free_port()), "--out", str(run))
    label_page = None
    try:
        ann = Person("ann", [page_url(trainer)], offset=1.0)
        deadline = time.monotonic() + 180

        def answer(count: int) -> None:
            writes = 0
            while writes < count and time.monotonic() < deadline:
                assert trainer.poll() is None, trainer.communicate()[0]
                if ann.step():
                    writes += 1
                    read_from_outside(db)  # between every two answers
                else:
                    time.sleep(0.05)
            assert writes == count, f"only {writes} of {count} answers in time"

        answer(8)  # on the trainer's own page
        assert_every_ack_is_in_the_file(db, [ann])  # and every other process sees them
        # A second process with the store open holds its locks for it, which would hide a
        # trainer that lost its own: so only now a `gapref label` page too.
        label_page = gapref("label", str(run), "--port", str(free_port()))
        ann.pages.append(page_url(label_page))
        answer(16)
        assert ann.undone > 0, "no answer was given while the trainer trained or refit"
    finally:
        for proc in (trainer, label_page):
            if proc is not None and proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
    assert_every_ack_is_in_the_file(db, [ann])


def test_two_people_answering_one_run_at_once_lose_nothing(tmp_path: Path) -> None:
    run, db = tmp_path / "two", tmp_path / "two" / "prefs.sqlite"
    trainer = gapref("train", *WEB_FLAGS, "--port", str(free_port()), "--out", str(run))
    try:
        page = page_url(trainer)
        people = [Person("ann", [page], 1.0), Person("bob", [page], 2.0)]
        stop = time.monotonic() + 25

        def label(person: Person) -> None:
            while time.monotonic() < stop and trainer.poll() is None:
                if not person.step():
                    time.sleep(0.01)

        threads = [threading.Thread(target=label, args=(p,)) for p in people]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert all(p.acked for p in people), "each person should have answered something"
    finally:
        if trainer.poll() is None:
            os.kill(trainer.pid, signal.SIGKILL)
            trainer.wait()
    assert_every_ack_is_in_the_file(db, people)
    with sqlite3.connect(db) as conn:
        active = conn.execute("SELECT query_id, labeler FROM labels WHERE active = 1").fetchall()
    expected = {q: p.name for p in people for (q, _), on in p.acked.items() if on}
    assert dict(active) == expected
