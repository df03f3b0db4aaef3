"""The labeling page as a person meets it: how soon a round's first pair plays, and how long
an answer waits for the next pair.

Everything is the real thing but the person: the page (FastAPI, in a thread, as ``gapref
train --teacher web`` serves it), the store, the trainer's :class:`WebTeacher` with its clip
renderer process, Hopper-v5 segments of the web default length (~1.5 s, 188 steps), and
headless Chromium driven by Playwright. The renderer is started first and left idle for
``--idle`` seconds, as it is while the learner trains before a round. Then each of
``--rounds`` rounds stores ``--queries`` queries and queues their clips, as the trainer does;
a simulated person, whose page is open and waiting, answers each pair ``--answer-every``
seconds after it starts playing, with the ← key.

Figures (from the page's own clock: a ``playing`` event of both clips):

- ``first_pair_seconds``: from a round's queries existing to its first pair playing;
- ``wait_seconds``: from an answer to the next pair playing (median and 95th percentile).

Targets: first pair ≤ 1 s, p95 wait ≤ 0.2 s. The last line is
``p95_wait_seconds=<s>``.

    python benchmarks/labeling_latency.py [--queries 12] [--rounds 2] [--answer-every 3]
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from _common import save  # type: ignore[import-not-found]  # noqa: E402
from clip_render import rollout_segment  # type: ignore[import-not-found]  # noqa: E402

from gapref.data.store import PreferenceStore  # noqa: E402
from gapref.envs import make_env  # noqa: E402
from gapref.feedback.config import FeedbackConfig, segment_length_of  # noqa: E402
from gapref.teachers.web import WebTeacher  # noqa: E402
from gapref.web.app import run_in_thread, stop  # noqa: E402

ENV = "Hopper-v5"
CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--autoplay-policy=no-user-gesture-required",
]
# Record when each clip starts playing, by the page's clock (Date.now(), the epoch in ms).
# Media events do not bubble; a capturing listener on the document sees them all.
RECORD_PLAYS = """
window.__plays = [];
document.addEventListener("playing", (event) => {
  window.__plays.push({ src: event.target.currentSrc || event.target.src, t: Date.now() });
}, true);
"""
CLIP = re.compile(r"/clips/(\d+)/([ab])")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def first_plays(page) -> dict[int, float]:  # type: ignore[no-untyped-def]
    """Per query id, the epoch second both of its clips had started playing (first time)."""
    seen: dict[tuple[int, str], float] = {}
    for play in page.evaluate("window.__plays"):
        match = CLIP.search(play["src"])
        if match:
            key = (int(match[1]), match[2])
            seen.setdefault(key, play["t"] / 1000.0)
    ids = {query for query, _ in seen}
    return {
        q: max(seen[(q, "a")], seen[(q, "b")]) for q in ids if (q, "b") in seen and (q, "a") in seen
    }


def wait_for_play(page, query_id: int, timeout: float) -> float:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        played = first_plays(page).get(query_id)
        if played is not None:
            return played
        time.sleep(0.02)
    raise TimeoutError(f"query {query_id}'s clips did not play within {timeout:g} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--queries", type=int, default=12, help="queries a round")
    parser.add_argument("--rounds", type=int, default=2, help="rounds")
    parser.add_argument("--answer-every", type=float, default=3.0, help="seconds a pair plays")
    parser.add_argument("--idle", type=float, default=8.0, help="renderer idle before a round")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    env = make_env(ENV)
    length = segment_length_of(FeedbackConfig(teacher="web"), env.unwrapped.dt)  # type: ignore[attr-defined]
    env.close()
    first_pair: list[float] = []
    waits: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        store = PreferenceStore(run / "prefs.sqlite")
        port, token = free_port(), "latency-benchmark"
        server, thread = run_in_thread(run, "127.0.0.1", port, token, "hop", store=store)
        teacher = WebTeacher(ENV, run, store)
        teacher.start_renderer()
        try:
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                page = browser.new_context(viewport={"width": 1100, "height": 700}).new_page()
                page.add_init_script(RECORD_PLAYS)
                page.goto(f"http://127.0.0.1:{port}/?token={token}")
                page.wait_for_selector("#name-input:focus", timeout=10_000)
                page.keyboard.type("benchmark")
                page.keyboard.press("Enter")
                seed = 0
                for round_index in range(args.rounds):
                    segments = []
                    for _ in range(2 * args.queries):
                        segments.append(rollout_segment(length, seed))
                        seed += 1
                    time.sleep(args.idle)  # the learner trains; the renderer waits, warm
                    ids = store.add_segments(segments)
                    pairs_ids = list(zip(ids[::2], ids[1::2], strict=True))
                    query_ids = store.add_queries(pairs_ids, round=round_index)
                    asked = time.time()
                    pairs = list(zip(segments[::2], segments[1::2], strict=True))
                    teacher.ask(query_ids, pairs)
                    played = wait_for_play(page, query_ids[0], timeout=60.0)
                    first_pair.append(played - asked)
                    print(
                        f"round {round_index}: first pair played {played - asked:.3f} s after "
                        "its queries existed",
                        flush=True,
                    )
                    for query_id, next_id in zip(query_ids, [*query_ids[1:], None], strict=True):
                        played = wait_for_play(page, query_id, timeout=60.0)
                        time.sleep(max(0.0, played + args.answer_every - time.time()))
                        answered = page.evaluate("Date.now()") / 1000.0
                        page.keyboard.press("ArrowLeft")
                        if next_id is None:
                            break
                        waits.append(wait_for_play(page, next_id, timeout=60.0) - answered)
                    deadline = time.monotonic() + 10.0
                    while len(store.active_labels(query_ids)) < len(query_ids):
                        if time.monotonic() > deadline:
                            raise TimeoutError("the page's answers did not all reach the store")
                        time.sleep(0.05)
                browser.close()
        finally:
            teacher.close()
            stop(server, thread)
            store.close()
    waits.sort()
    p95 = waits[min(len(waits) - 1, round(0.95 * (len(waits) - 1)))]
    median = statistics.median(waits)
    path = save(
        "labeling_latency",
        vars(args)
        | {
            "env": ENV,
            "segment_length": length,
            "first_pair_seconds": first_pair,
            "wait_seconds": waits,
            "median_wait_seconds": median,
            "p95_wait_seconds": p95,
        },
    )
    print(f"first_pair_seconds={','.join(f'{s:.3f}' for s in first_pair)} (target <= 1)")
    print(f"median_wait_seconds={median:.3f}")
    print(f"wrote {path}")
    print(f"p95_wait_seconds={p95:.3f}")


if __name__ == "__main__":
    main()
