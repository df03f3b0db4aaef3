"""`gapref train --teacher web` end to end: a person answers over HTTP, training goes on."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path

import httpx

from gapref.data.store import PreferenceStore
from procs import free_port


def test_a_person_on_the_page_teaches_a_short_run(tmp_path: Path) -> None:
    run, port = tmp_path / "web", free_port()
    cmd = [
        sys.executable,
        "-m",
        "gapref.cli",
        "train",
        "--env",
        "Hopper-v5",
        "--method",
        "human-175",
        "--teacher",
        "web",
        "--task",
        "hop to the right",
        "--steps",
        "800",
        "--num-envs",
        "2",
        "--learning-starts",
        "400",
        "--labels-initial",
        "3",
        "--labels-per-round",
        "2",
        "--feedback-every",
        "400",
        "--segment-length",
        "10",
        "--eval-every",
        "800",
        "--eval-episodes",
        "1",
        "--port",
        str(port),
        "--out",
        str(run),
        "--nets",
        "tiny",
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        url = None
        for line in proc.stdout:
            if match := re.search(r"Label at (http://\S+/\?token=(\S+))", line):
                url, token = match.group(1), match.group(2)
                break
        assert url, "the URL of the labeling page was not printed"
        base, headers = f"http://127.0.0.1:{port}", {"X-Gapref-Token": token}
        # The first round waits for its 3 answers; training goes on while the person labels,
        # so the run may end, and the page with it, before the last round's 2 are given.
        answered, deadline = 0, time.monotonic() + 240
        while answered < 5 and time.monotonic() < deadline:
            try:
                nxt = httpx.get(f"{base}/api/next", headers=headers, timeout=10).json()
                if nxt["query_id"] is None or not nxt.get("clips_ready", True):
                    time.sleep(0.2)
                    continue
                assert nxt["task"] == "hop to the right"
                clip = httpx.get(base + nxt["clip_a"], timeout=10)
                assert clip.status_code == 200 and clip.content[4:8] == b"ftyp"
                reply = httpx.post(
                    f"{base}/api/answer",
                    headers=headers,
                    timeout=10,
                    json={
                        "query_id": nxt["query_id"],
                        "choice": "left",
                        "seconds": 2.5,
                        "labeler": "tester",
                    },
                )
            except httpx.TransportError:
                assert answered >= 3, "the page stopped before the first round's answers"
                break  # the run finished
            assert reply.status_code == 200, reply.text
            answered += 1
        rest, _ = proc.communicate(timeout=240)
    finally:
        proc.kill()
    assert proc.returncode == 0, rest
    assert 3 <= answered <= 5
    with PreferenceStore(run / "prefs.sqlite") as store:
        assert store.label_counts()["human"] == answered  # every answer given, kept
        assert store.human_seconds() == answered * 2.5
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    first, last = [r["feedback/labels_human"] for r in rows if "feedback/round" in r]
    # The last round's fit holds those of its 2 answers given before it ran (a race: 0-2).
    assert first == 3 and 3 <= last <= answered, (first, last, answered)
    assert json.loads((run / "status.json").read_text())["phase"] == "finished"
