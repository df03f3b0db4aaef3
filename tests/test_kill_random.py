"""`kill -9` a real run at seeded random moments in every phase; nothing stored is lost.

One run is killed again and again, each time in a phase picked in turn (SAC updates, a label
round, the reward fit that follows it, a checkpoint write) after a seeded random delay, and
resumed each time. After every kill: every label row seen before is unchanged, no query has two
active labels, and metrics.jsonl parses; at the end the run finishes its budget.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from procs import wait_for
from test_resume import FLAGS

KILLS = 12
# Twice test_resume's budget: every kill sends the run back to its last checkpoint, and twelve
# of them must land before it can finish.
STEPS = 4800
RUN_FLAGS = [*FLAGS[: FLAGS.index("--steps")], "--steps", str(STEPS)]
RUN_FLAGS += FLAGS[FLAGS.index("--steps") + 2 :]


def label_rows(run: Path) -> dict[int, tuple]:
    try:
        with sqlite3.connect(run / "prefs.sqlite") as conn:
            return {r[0]: r for r in conn.execute("SELECT * FROM labels")}
    except sqlite3.Error:  # not created yet
        return {}


def metrics(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def sac_step(run: Path) -> int:
    """The newest env step at which SAC losses were logged (0 before any)."""
    try:
        return max((r["step"] for r in metrics(run) if "sac/critic_loss" in r), default=0)
    except json.JSONDecodeError:  # a line being written right now
        return 0


def trigger(phase: str, run: Path) -> Callable[[], bool]:
    """When ``phase`` is under way in the process training in ``run``, judged from outside."""
    if phase == "checkpoint write":
        return lambda: (run / "checkpoints" / ".latest.ckpt.tmp").exists()
    if phase == "SAC updates":
        seen = sac_step(run)
        return lambda: sac_step(run) > seen
    seen_labels = len(label_rows(run))  # a label round, and the reward fit just after it
    return lambda: len(label_rows(run)) > seen_labels


PHASES = {  # phase -> the random delay, in seconds, between its trigger and the kill
    "SAC updates": (0.0, 0.4),
    "label round": (0.0, 0.02),
    "reward fit": (0.05, 0.4),
    "checkpoint write": (0.0, 0.0),
}


@pytest.mark.slow  # twelve starts of a real run: about 4 minutes on two cores
def test_kill_9_at_random_moments_in_every_phase_loses_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(2026)
    run = tmp_path / "run"
    first = [sys.executable, "-m", "gapref.cli", "train", *RUN_FLAGS, "--out", str(run)]
    again = [sys.executable, "-m", "gapref.cli", "train", "--resume", str(run), "--no-progress"]
    seen: dict[int, tuple] = {}
    hit: list[str] = []
    kills = 0
    for attempt in range(KILLS + 8):
        if kills == KILLS:
            break
        phase = list(PHASES)[attempt % len(PHASES)]
        proc = subprocess.Popen(
            first if attempt == 0 else again, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
        )
        # Wait until the process runs (its config is read and the store is open) to judge
        # the phase from what it has written so far.
        wait_for(lambda: (run / "run.lock").exists(), proc, timeout=60)
        reached = wait_for(trigger(phase, run), proc, timeout=60)
        if reached:
            low, high = PHASES[phase]
            time.sleep(rng.uniform(low, high))
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            kills += 1
            if reached:
                hit.append(phase)
        proc.wait()
        assert proc.returncode in (-signal.SIGKILL, 0), proc.stderr.read().decode()

        rows = label_rows(run)
        assert all(rows.get(i) == row for i, row in seen.items()), f"a label changed ({phase})"
        seen = rows
        with sqlite3.connect(run / "prefs.sqlite") as conn:
            twice = conn.execute(
                "SELECT COUNT(*) FROM (SELECT query_id FROM labels WHERE active = 1"
                " GROUP BY query_id HAVING COUNT(*) > 1)"
            ).fetchone()[0]
        assert twice == 0, f"a query has two active labels after a kill in {phase}"
        metrics(run)  # parses, or raises
        if proc.returncode == 0:
            break
    assert kills >= 10, f"only {kills} kills landed before the run finished"
    assert set(hit) >= {"SAC updates", "label round", "reward fit"}, hit

    done = subprocess.run(again, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert all(label_rows(run).get(i) == row for i, row in seen.items())
    rows = metrics(run)
    assert rows[-1]["done"] is True and rows[-1]["step"] >= STEPS
    with sqlite3.connect(run / "prefs.sqlite") as conn:
        pending = conn.execute("SELECT COUNT(*) FROM queries WHERE status = 'pending'")
        assert pending.fetchone()[0] == 0
        per_round = dict(conn.execute("SELECT round, COUNT(*) FROM queries GROUP BY round"))
    # No round was asked twice however often it was killed: 20 first, then 10 a round.
    assert per_round[0] == 20 and all(c == 10 for r, c in per_round.items() if r > 0)
    assert sorted(per_round) == list(range(len(per_round)))
