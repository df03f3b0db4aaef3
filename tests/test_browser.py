"""A real browser: open the page, watch both clips play, press → and u, check the store.

Drives Debian's Chromium with Python Playwright (never `playwright install`: no download).
Marked ``browser``; part of ``make test``, skipped where /usr/bin/chromium is missing.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from gapref.data.store import PreferenceStore
from gapref.types import Segment

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed"),
]
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fake_clip(path: Path, shade: int) -> None:
    frames = [np.full((96, 128, 3), (shade + 4 * i) % 255, np.uint8) for i in range(50)]
    imageio.mimwrite(
        path,
        frames,
        fps=25,
        codec="libx264",
        pixelformat="yuv420p",
        macro_block_size=16,
        ffmpeg_params=["-movflags", "+faststart"],
    )


@pytest.fixture
def labeling_run(tmp_path: Path) -> tuple[Path, int]:
    run = tmp_path / "run"
    (run / "clips").mkdir(parents=True)
    rng = np.random.default_rng(0)
    seg = [
        Segment(
            obs=rng.normal(size=(5, 3)).astype(np.float32),
            act=rng.normal(size=(5, 2)).astype(np.float32),
            true_reward=np.zeros(5, np.float32),
            sim_state=np.zeros((5, 4)),
        )
        for _ in range(2)
    ]
    with PreferenceStore(run / "prefs.sqlite") as store:
        ids = store.add_segments(seg)
        query_id = store.add_query(ids[0], ids[1], round=0, target="human")
    fake_clip(run / "clips" / f"{query_id}_a.mp4", 40)
    fake_clip(run / "clips" / f"{query_id}_b.mp4", 160)
    return run, query_id


def test_label_in_a_real_browser(labeling_run: tuple[Path, int]) -> None:
    from playwright.sync_api import sync_playwright

    from gapref.web.app import run_in_thread, stop

    run, query_id = labeling_run
    port, token = free_port(), "t0ken-for-the-browser-test"
    server, thread = run_in_thread(run, "127.0.0.1", port, token, "hop forward fast")
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.goto(f"http://127.0.0.1:{port}/?token={token}")
            page.fill("#name-input", "Ada")
            page.click("#name-form button[type=submit]")
            page.wait_for_function(
                "() => ['video-a', 'video-b'].every(id => { const v = document.getElementById(id);"
                " return v && !v.paused && v.currentTime > 0; })",
                timeout=20_000,
            )
            assert "hop forward fast" in page.inner_text("#task")
            page.wait_for_selector("button[data-choice='right']:enabled", timeout=10_000)
            time.sleep(0.3)  # the person watches for a moment
            if shot := os.environ.get("GAPREF_SCREENSHOT"):
                page.screenshot(path=shot)
            page.keyboard.press("ArrowRight")
            label = wait_for_label(run, query_id)
            assert label.p == 0.0 and label.source == "human" and label.labeler == "Ada"
            assert label.seconds > 0
            page.wait_for_selector("#undo:enabled", timeout=10_000)  # the page saw the reply
            page.keyboard.press("u")
            assert wait_until_pending(run, query_id)
            browser.close()
    finally:
        stop(server, thread)


def test_a_key_pressed_before_the_clips_start_says_so_and_stores_nothing(
    labeling_run: tuple[Path, int],
) -> None:
    """The right clip is held back, so the clips cannot start together: the answer key
    tells the person to wait, nothing reaches the store, and once the clip arrives and both
    play the message goes and the same key is taken."""
    from playwright.sync_api import Route, sync_playwright

    from gapref.web.app import run_in_thread, stop

    run, query_id = labeling_run
    port, token = free_port(), "t0ken-for-the-early-key"
    server, thread = run_in_thread(run, "127.0.0.1", port, token, "hop forward fast")
    held: list[Route] = []
    holding = [True]

    def hold_back(route: Route) -> None:
        if holding[0]:
            held.append(route)
        else:
            route.continue_()

    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
            page = browser.new_page(viewport={"width": 1100, "height": 700})
            page.route(f"**/clips/{query_id}/b*", hold_back)
            page.goto(f"http://127.0.0.1:{port}/?token={token}")
            page.fill("#name-input", "Ada")
            page.click("#name-form button[type=submit]")
            page.wait_for_function(
                f"() => document.getElementById('video-b').src.includes('/clips/{query_id}/b')"
            )
            page.keyboard.press("ArrowLeft")
            page.wait_for_selector("#message.info", timeout=10_000)
            assert "have not started yet" in page.inner_text("#message")
            with PreferenceStore(run / "prefs.sqlite") as store:
                assert store.active_labels([query_id]) == {}
            holding[0] = False
            for route in held:
                route.continue_()
            page.wait_for_selector("button[data-choice='left']:enabled", timeout=20_000)
            assert page.inner_text("#message") == ""
            page.keyboard.press("ArrowLeft")
            assert wait_for_label(run, query_id).p == 1.0
            browser.close()
    finally:
        stop(server, thread)


def wait_for_label(run: Path, query_id: int, timeout: float = 10.0):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    with PreferenceStore(run / "prefs.sqlite") as store:
        while time.monotonic() < deadline:
            found = store.active_labels([query_id])
            if query_id in found:
                return found[query_id]
            time.sleep(0.05)
    raise AssertionError("the answer never reached the store")


def wait_until_pending(run: Path, query_id: int, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    with PreferenceStore(run / "prefs.sqlite") as store:
        while time.monotonic() < deadline:
            if store.query(query_id).status == "pending":
                return True
            time.sleep(0.05)
    return False


def test_two_people_label_one_run_from_the_keyboard(tmp_path: Path) -> None:
    """Two browser contexts, two names, two pending queries: each person is served their
    own (never both the same), and each labels from the keyboard alone (name, Enter, ←).
    Asked for second opinions on every query, each is then shown the other's pair, marked
    as a second look, and that answer is kept apart from the labels."""
    from playwright.sync_api import sync_playwright

    from gapref.web.app import run_in_thread, stop

    run = tmp_path / "run"
    (run / "clips").mkdir(parents=True)
    zeros = np.zeros((5, 3), np.float32)
    seg = Segment(obs=zeros, act=zeros[:, :2], true_reward=zeros[:, 0], sim_state=zeros)
    with PreferenceStore(run / "prefs.sqlite") as store:
        ids = store.add_segments([seg, seg])
        queries = store.add_queries([(ids[0], ids[1])] * 2, round=0, target="human")
    for query_id in queries:
        fake_clip(run / "clips" / f"{query_id}_a.mp4", 40)
        fake_clip(run / "clips" / f"{query_id}_b.mp4", 160)
    port, token = free_port(), "t0ken-for-two-people"
    server, thread = run_in_thread(
        run, "127.0.0.1", port, token, "hop forward fast", second_opinions=1.0
    )
    # The page takes an answer once both clips have started together and it has enabled its
    # buttons; a clip can be playing a moment before that, and a key pressed then is ignored.
    answerable = "button[data-choice='right']:enabled"
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
            pages = []
            for name in ("Ada", "Bob"):
                page = browser.new_context(viewport={"width": 1100, "height": 700}).new_page()
                page.goto(f"http://127.0.0.1:{port}/?token={token}")
                page.wait_for_selector("#name-input:focus", timeout=10_000)  # first keystroke
                page.keyboard.type(name)
                page.keyboard.press("Enter")
                page.wait_for_selector(answerable, timeout=20_000)
                pages.append(page)
            for page in pages:
                page.keyboard.press("ArrowLeft")
            deadline = time.monotonic() + 10.0
            with PreferenceStore(run / "prefs.sqlite") as store:
                while time.monotonic() < deadline:
                    labels = store.active_labels(queries)
                    if len(labels) == 2:
                        break
                    time.sleep(0.05)
            assert sorted(label.labeler for label in labels.values()) == ["Ada", "Bob"]
            assert all(label.p == 1.0 for label in labels.values())
            for page in pages:  # now each is shown the other's pair, as a second look
                page.wait_for_selector("#second-look:not([hidden])", timeout=10_000)
                page.wait_for_selector(answerable, timeout=20_000)
                page.keyboard.press("ArrowRight")
            deadline = time.monotonic() + 10.0
            with PreferenceStore(run / "prefs.sqlite") as store:
                while time.monotonic() < deadline and len(store.second.history()) < 2:
                    time.sleep(0.05)
                second = store.second.history()
                assert store.active_labels(queries) == labels  # the labels are untouched
            firsts = {q: label.labeler for q, label in labels.items()}
            assert len(second) == 2 and all(row["p"] == 0.0 for row in second)
            assert all(row["labeler"] != firsts[row["query_id"]] for row in second)
            browser.close()
    finally:
        stop(server, thread)
