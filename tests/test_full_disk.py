"""a disk that fills during a run stops it in one sentence; every label is kept.

The run trains on a small tmpfs of its own; once it has labels, a filler file takes the rest of
the space. The run must stop with a non-zero exit and one sentence naming the path and the
``--resume`` command, keep every label row, and finish with ``--resume`` once space is back.
Needs root (to mount the tmpfs); skipped elsewhere.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from procs import wait_for
from test_resume import FLAGS, STEPS


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)], capture_output=True
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(disk: Path) -> Path:
    """Take every free byte of ``disk`` with one file; returns it."""
    filler = disk / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        for size in (1 << 20, 4096, 1):  # then the last partial megabyte, byte-exact
            try:
                while os.write(fd, b"\0" * size):
                    pass
            except OSError:
                pass
    finally:
        os.close(fd)
    return filler


def label_rows(run: Path) -> dict[int, tuple]:
    with sqlite3.connect(f"file:{run / 'prefs.sqlite'}?mode=ro", uri=True) as conn:
        return {r[0]: r for r in conn.execute("SELECT * FROM labels")}


@pytest.mark.slow  # two starts of a real run, one on a filling disk: about a minute on two cores
def test_a_full_disk_stops_the_run_in_one_sentence_and_resume_finishes(small_disk: Path) -> None:
    run = small_disk / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gapref.cli", "train", *FLAGS, "--out", str(run)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # After the second label round, so that the disk fills while labels keep coming.
        assert wait_for(lambda: _label_count(run) >= 30, proc, timeout=300), proc.communicate()[1]
        filler = fill(small_disk)
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = label_rows(run)
    assert proc.returncode not in (0, None)
    lines = [x for x in err.strip().splitlines() if x.startswith("gapref:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"cannot write to {run}/" in lines[0], lines[0]  # the file, not only the folder
    assert f"gapref train --resume {run}" in lines[0], lines[0]
    assert "No space left on device" in lines[0] or "disk is full" in lines[0], lines[0]
    assert len(before) >= 30

    os.unlink(filler)
    done = subprocess.run(
        [sys.executable, "-m", "gapref.cli", "train", "--resume", str(run), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=600,  # generous: beside a running grid 300 s was too few
    )
    assert done.returncode == 0, done.stderr
    after = label_rows(run)
    assert all(after[i] == row for i, row in before.items()), "a label changed or vanished"
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["done"] is True and rows[-1]["step"] >= STEPS


def _label_count(run: Path) -> int:
    try:
        return len(label_rows(run))
    except sqlite3.Error:
        return 0
