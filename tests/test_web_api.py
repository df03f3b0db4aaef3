"""Tests for the labeling web API: answers reach the store, and nothing malformed does."""

from __future__ import annotations

import socket
import sqlite3
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from gapref.data.store import PreferenceStore
from gapref.types import Label, Segment
from gapref.web.app import create_app, run_in_thread, serve, stop

H, OBS, ACT, STATE = 5, 3, 2, 4
TOKEN = "test-token-123"
TASK = "walk forward without falling"
AUTH = {"X-Gapref-Token": TOKEN}


def make_segment(rng: np.random.Generator) -> Segment:
    return Segment(
        obs=rng.standard_normal((H, OBS)).astype(np.float32),
        act=rng.uniform(-1, 1, (H, ACT)).astype(np.float32),
        true_reward=rng.standard_normal(H).astype(np.float32),
        sim_state=rng.standard_normal((H, STATE)),
    )


@pytest.fixture
def run_dir(tmp_path: Path, rng: np.random.Generator) -> Path:
    """A run folder with 3 pending human queries (ids 1, 2, 3) and their fake clips."""
    run = tmp_path / "run"
    with PreferenceStore(run / "prefs.sqlite") as store:
        seg_ids = store.add_segments([make_segment(rng) for _ in range(6)])
        query_ids = store.add_queries(list(zip(seg_ids[::2], seg_ids[1::2], strict=True)), round=0)
    assert query_ids == [1, 2, 3]
    (run / "clips").mkdir()
    for query_id in query_ids:
        for side in "ab":
            (run / "clips" / f"{query_id}_{side}.mp4").write_bytes(f"mp4 {query_id}{side}".encode())
    return run


@pytest.fixture
def app(run_dir: Path) -> FastAPI:
    return create_app(run_dir, TOKEN, TASK)


@pytest.fixture
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app) as test_client:
        yield test_client


def store_of(app: FastAPI) -> PreferenceStore:
    return app.state.store


def label_rows(run_dir: Path) -> list[tuple]:
    with sqlite3.connect(run_dir / "prefs.sqlite") as conn:
        return conn.execute("SELECT * FROM labels ORDER BY id").fetchall()


def answer(client: TestClient, query_id: int, choice: str = "left", **extra: object):
    body = {"query_id": query_id, "choice": choice, "seconds": 4.5, "labeler": "Ada"} | extra
    return client.post("/api/answer", json=body, headers=AUTH)


@pytest.mark.parametrize(
    ("choice", "p"), [("left", 1.0), ("right", 0.0), ("equal", 0.5), ("incomparable", None)]
)
def test_answer_is_stored_as_a_human_label(
    client: TestClient, app: FastAPI, run_dir: Path, choice: str, p: float | None
) -> None:
    response = answer(client, 2, choice, seconds=7.25, labeler="  Ada Lovelace  ")
    assert response.status_code == 200
    assert response.json() == {"stored": True, "query_id": 2, "second_opinion": False}
    [row] = label_rows(run_dir)
    # labels(id, query_id, p, source, seconds, labeler, active, created)
    assert row[1:7] == (2, p, "human", 7.25, "Ada Lovelace", 1)
    assert store_of(app).query(2).status == "answered"
    assert store_of(app).human_seconds() == 7.25


def test_second_answer_is_refused_and_the_first_kept(client: TestClient, run_dir: Path) -> None:
    assert answer(client, 1, "left").status_code == 200
    response = answer(client, 1, "right")
    assert response.status_code == 409
    assert response.json()["detail"] == "query 1 was already answered; the first answer is kept"
    [row] = label_rows(run_dir)
    assert row[2] == 1.0


def test_undo_reopens_the_query_and_a_new_answer_works(
    client: TestClient, app: FastAPI, run_dir: Path
) -> None:
    assert answer(client, 1, "left").status_code == 200
    response = client.post("/api/undo", json={"query_id": 1, "labeler": "Ada"}, headers=AUTH)
    assert response.status_code == 200
    assert response.json()["reopened"] is True
    assert store_of(app).query(1).status == "pending"
    reopened = client.get("/api/next", params={"labeler": "Ada"}, headers=AUTH)
    assert reopened.json()["query_id"] == 1
    assert answer(client, 1, "right").status_code == 200
    rows = label_rows(run_dir)
    assert [(r[2], r[6]) for r in rows] == [(1.0, 0), (0.0, 1)]  # the undone one kept, inactive


def test_undo_of_a_never_answered_query_is_a_conflict(client: TestClient, run_dir: Path) -> None:
    response = client.post("/api/undo", json={"query_id": 3, "labeler": "Ada"}, headers=AUTH)
    assert response.status_code == 409
    assert "query 3" in response.json()["detail"]
    assert label_rows(run_dir) == []


@pytest.mark.parametrize("source", ["discriminator", "oracle", "simulated_human"])
def test_undo_of_a_machine_label_is_refused_and_changes_nothing(
    client: TestClient, app: FastAPI, run_dir: Path, source: str
) -> None:
    store_of(app).answer(1, Label(p=1.0, source=source))
    before = label_rows(run_dir)
    response = client.post("/api/undo", json={"query_id": 1, "labeler": "Ada"}, headers=AUTH)
    assert response.status_code == 409
    detail = response.json()["detail"]
    assert "query 1" in detail and "only a person's own answers can be undone" in detail
    assert label_rows(run_dir) == before
    assert store_of(app).query(1).status == "answered"


def test_undo_of_another_persons_answer_is_refused(client: TestClient, run_dir: Path) -> None:
    assert answer(client, 1, labeler="Ada").status_code == 200
    response = client.post("/api/undo", json={"query_id": 1, "labeler": "Bob"}, headers=AUTH)
    assert response.status_code == 409
    assert response.json()["detail"] == (
        "query 1 was answered by 'Ada', not by 'Bob'; only the person who gave an answer can "
        "undo it."
    )
    assert [r[6] for r in label_rows(run_dir)] == [1]


def test_a_full_disk_is_507_in_one_sentence_and_keeps_earlier_answers(
    client: TestClient, app: FastAPI, run_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert answer(client, 1).status_code == 200
    store = store_of(app)
    real = store._file.conn  # the connection the store's transactions commit on

    class FullDisk:
        """The store's connection, but every COMMIT fails as SQLite does on a full disk."""

        in_transaction = False

        def execute(self, sql: str, *args: object) -> object:
            if sql == "COMMIT":
                self.in_transaction = real.in_transaction
                raise sqlite3.OperationalError("database or disk is full")
            return real.execute(sql, *args)

    full = FullDisk()
    monkeypatch.setattr(store._file, "conn", full)
    monkeypatch.setattr(sqlite3.OperationalError, "sqlite_errorname", "SQLITE_FULL", raising=False)
    response = answer(client, 2)
    assert response.status_code == 507
    detail = response.json()["detail"]
    assert "the disk is full" in detail and "prefs.sqlite" in detail and "answer again" in detail
    monkeypatch.setattr(store._file, "conn", real)
    assert not real.in_transaction  # rolled back whole
    assert [r[1] for r in label_rows(run_dir)] == [1]
    assert answer(client, 2).status_code == 200  # space is back: the store works on


def test_unknown_query_is_not_found(client: TestClient, run_dir: Path) -> None:
    assert answer(client, 99).status_code == 404
    undo = client.post("/api/undo", json={"query_id": 99, "labeler": "Ada"}, headers=AUTH)
    assert undo.status_code == 404
    assert "query 99" in undo.json()["detail"]
    assert client.get("/clips/99/a", headers=AUTH).status_code == 404
    assert label_rows(run_dir) == []


def test_clips_are_served_by_id_and_side(client: TestClient, run_dir: Path) -> None:
    response = client.get("/clips/2/b", params={"token": TOKEN})
    assert response.status_code == 200
    assert response.headers["content-type"] == "video/mp4"
    assert response.content == b"mp4 2b"
    (run_dir / "clips" / "3_a.mp4").unlink()
    missing = client.get("/clips/3/a", headers=AUTH)
    assert missing.status_code == 404
    assert "not rendered yet" in missing.json()["detail"]
    assert client.get("/clips/1/c", headers=AUTH).status_code == 422
    # A path from the client never reaches the filesystem: it is not even a route.
    assert client.get("/clips/..%2Fprefs.sqlite/a", headers=AUTH).status_code in (404, 422)


@pytest.mark.parametrize("method", ["next", "answer", "clip"])
def test_calls_without_the_right_token_are_refused(
    client: TestClient, run_dir: Path, method: str
) -> None:
    def call(headers: dict[str, str], params: dict[str, str]) -> httpx.Response:
        if method == "next":
            return client.get("/api/next", headers=headers, params=params)
        if method == "clip":
            return client.get("/clips/1/a", headers=headers, params=params)
        body = {"query_id": 1, "choice": "left", "seconds": 1.0, "labeler": "Ada"}
        return client.post("/api/answer", json=body, headers=headers, params=params)

    missing = call({}, {})
    assert missing.status_code == 401
    assert missing.json() == {
        "detail": "missing token: open the URL that gapref printed (it ends with ?token=...)"
    }
    for headers, params in (({"X-Gapref-Token": "nope"}, {}), ({}, {"token": "wrong"})):
        wrong = call(headers, params)
        assert wrong.status_code == 403
        detail = wrong.json()["detail"]
        assert detail.startswith("the token is wrong") and detail.endswith(
            "URL that gapref printed (it ends with ?token=...)."
        )
    assert call({}, {"token": "wrong-é"}).status_code == 403  # non-ASCII does not crash
    assert label_rows(run_dir) == []


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"query_id": 1, "choice": "up", "seconds": 1.0, "labeler": "Ada"}, "choice", "left"),
        ({"query_id": 1, "choice": "left", "seconds": -1, "labeler": "Ada"}, "seconds", "0 to"),
        ({"query_id": 1, "choice": "left", "seconds": 3601, "labeler": "Ada"}, "seconds", "3600"),
        ({"query_id": 1, "choice": "left", "seconds": "3", "labeler": "Ada"}, "seconds", "number"),
        ({"choice": "left", "seconds": 1.0, "labeler": "Ada"}, "query_id", "missing"),
        ({"query_id": "1", "choice": "left", "seconds": 1.0, "labeler": "Ada"}, "query_id", "id"),
        ({"query_id": 1, "choice": "left", "seconds": 1, "labeler": "  "}, "labeler", "name"),
        (
            {"query_id": 1, "choice": "left", "seconds": 1.0, "labeler": "Ada", "p": 0.9},
            "p",
            "not an accepted field",
        ),
        ([1, 2], "body", "JSON object"),
    ],
)
def test_malformed_answers_are_refused_in_one_sentence(
    client: TestClient, run_dir: Path, body: object, field: str, words: str
) -> None:
    before = label_rows(run_dir)
    response = client.post("/api/answer", json=body, headers=AUTH)
    assert response.status_code == 422
    detail = response.json()["detail"]
    assert isinstance(detail, str)
    assert field in detail and words in detail
    assert detail.endswith(".") and detail.count("; ") == 1
    assert label_rows(run_dir) == before


def test_choice_sentence_lists_what_is_accepted(client: TestClient) -> None:
    body = {"query_id": 1, "choice": "up", "seconds": 1.0, "labeler": "Ada"}
    detail = client.post("/api/answer", json=body, headers=AUTH).json()["detail"]
    assert detail == "choice: 'up' is not accepted; use left, right, equal or incomparable."


@pytest.mark.parametrize(
    ("content", "content_type"),
    [
        (b"this is not json", "application/json"),
        (b'{"query_id": 1,', "application/json"),
        (b"", "application/json"),
        (b"choice=left", "text/plain"),
    ],
)
def test_a_body_that_is_not_json_is_refused(
    client: TestClient, run_dir: Path, content: bytes, content_type: str
) -> None:
    before = label_rows(run_dir)
    headers = AUTH | {"Content-Type": content_type}
    for path in ("/api/answer", "/api/undo"):
        response = client.post(path, content=content, headers=headers)
        assert response.status_code == 422
        detail = response.json()["detail"]
        assert isinstance(detail, str) and "JSON" in detail
        assert label_rows(run_dir) == before


def test_malformed_undo_is_refused(client: TestClient, run_dir: Path) -> None:
    assert answer(client, 1).status_code == 200
    before = label_rows(run_dir)
    for body in ({"query_id": 1}, {"query_id": 1, "labeler": "Ada", "force": True}):
        response = client.post("/api/undo", json=body, headers=AUTH)
        assert response.status_code == 422
        assert label_rows(run_dir) == before


def test_next_gives_the_oldest_pending_query_then_none(client: TestClient) -> None:
    assert answer(client, 1).status_code == 200
    data = client.get("/api/next", params={"labeler": "Ada"}, headers=AUTH).json()
    assert data["query_id"] == 2
    assert data["clip_a"] == f"/clips/2/a?token={TOKEN}"
    assert data["clip_b"] == f"/clips/2/b?token={TOKEN}"
    assert data["clips_ready"] is True
    assert data["task"] == TASK
    assert (data["pending"], data["answered"], data["human_seconds"]) == (2, 1, 4.5)
    assert data["status"] == {}  # no status.json yet
    assert client.get(data["clip_a"]).content == b"mp4 2a"  # the URL works as given
    for query_id in (2, 3):
        assert answer(client, query_id).status_code == 200
    done = client.get("/api/next", headers=AUTH).json()
    assert done["query_id"] is None
    assert (done["pending"], done["answered"]) == (0, 3)


def test_status_reads_the_trainers_status_file(client: TestClient, run_dir: Path) -> None:
    status = '{"phase": "waiting for labels", "env_step": 12000, "steps": 200000, "needed": 3}'
    (run_dir / "status.json").write_text(status)
    data = client.get("/api/status", headers=AUTH).json()
    assert data["status"]["phase"] == "waiting for labels"
    assert data["status"]["needed"] == 3
    assert data["label_counts"]["human"] == 0
    (run_dir / "status.json").write_text('{"phase": "trai')  # caught mid-write
    assert client.get("/api/status", headers=AUTH).json()["status"] == {}


def test_page_and_static_files_need_no_token(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200
    assert "text/html" in page.headers["content-type"]
    assert "/static/label.js" in page.text
    for name in ("label.js", "style.css"):
        assert client.get(f"/static/{name}").status_code == 200


def test_serve_refuses_a_non_loopback_host(run_dir: Path) -> None:
    for host in ("0.0.0.0", "192.168.1.5", "example.org"):
        with pytest.raises(ValueError, match="--allow-remote"):
            serve(run_dir, host=host)
    with pytest.raises(ValueError, match="--allow-remote"):
        run_in_thread(run_dir, "0.0.0.0", 8765, TOKEN, TASK)


def test_create_app_refuses_a_missing_run_folder(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="does not exist"):
        create_app(tmp_path / "nope", TOKEN, TASK)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_run_in_thread_serves_until_stopped(run_dir: Path) -> None:
    port = free_port()
    server, thread = run_in_thread(run_dir, "127.0.0.1", port, TOKEN, TASK)
    try:
        url = f"http://127.0.0.1:{port}/api/status"
        response = httpx.get(url, headers=AUTH, timeout=5.0)
        assert response.status_code == 200
        assert response.json()["pending"] == 3
        assert httpx.get(url, timeout=5.0).status_code == 401
    finally:
        stop(server, thread)
    assert not thread.is_alive()


def test_two_people_are_served_different_queries(client: TestClient) -> None:
    """Each person is served a query nobody else holds; asking again keeps it (the lease is
    renewed), and another person's answer to it frees the next one for them (3 pending)."""

    def next_for(name: str) -> int | None:
        response = client.get("/api/next", params={"labeler": name}, headers=AUTH)
        assert response.status_code == 200
        return response.json()["query_id"]

    ada, bob = next_for("Ada"), next_for("Bob")
    assert (ada, bob) == (1, 2)
    assert next_for("Ada") == 1 and next_for("Bob") == 2  # each keeps their own
    assert next_for("Cy") == 3 and next_for("Dee") is None  # all three are held
    body = {"query_id": 1, "choice": "left", "seconds": 2.0, "labeler": "Ada"}
    assert client.post("/api/answer", json=body, headers=AUTH).status_code == 200
    assert next_for("Dee") is None and next_for("Ada") is None  # nothing left unheld
    too_long = client.get("/api/next", params={"labeler": "x" * 101}, headers=AUTH)
    assert too_long.status_code == 422
    assert "labeler" in too_long.json()["detail"] and "1 to 100" in too_long.json()["detail"]


def test_a_lease_lapses_when_its_page_stops_asking(run_dir: Path) -> None:
    from gapref.web.leases import Leases

    now = [0.0]
    leases = Leases(seconds=120.0, clock=lambda: now[0])
    with PreferenceStore(run_dir / "prefs.sqlite") as store:
        assert leases.next_for(store, "Ada")[0].id == 1  # type: ignore[union-attr]
        now[0] = 100.0
        assert leases.next_for(store, "Bob")[0].id == 2  # type: ignore[union-attr]
        assert leases.holder(1) == "Ada"
        now[0] = 121.0  # Ada's page closed: her lease lapsed, Bob's (renewed at 100) holds
        assert leases.holder(1) is None and leases.holder(2) == "Bob"
        assert leases.next_for(store, "Cy")[0].id == 1  # type: ignore[union-attr]


def test_each_person_is_shown_their_own_count_and_pace(client: TestClient) -> None:
    def yours(name: str) -> dict:
        return client.get("/api/next", params={"labeler": name}, headers=AUTH).json()["yours"]

    assert yours("Ada") == {"answers": 0, "median_seconds": None}
    for query_id, seconds in ((1, 2.0), (2, 6.0)):
        body = {"query_id": query_id, "choice": "left", "seconds": seconds, "labeler": "Ada"}
        assert client.post("/api/answer", json=body, headers=AUTH).status_code == 200
    assert yours("Ada") == {"answers": 2, "median_seconds": 4.0}
    assert yours("Bob") == {"answers": 0, "median_seconds": None}


def test_shown_twice_picks_about_its_share_of_ids_and_the_same_ones_each_time() -> None:
    from gapref.data.second_opinions import shown_twice

    ids = range(1, 2001)
    picked = [q for q in ids if shown_twice(q, 0.2)]
    assert 300 <= len(picked) <= 500  # 400 expected
    assert picked == [q for q in ids if shown_twice(q, 0.2)]
    assert not any(shown_twice(q, 0.0) for q in ids) and all(shown_twice(q, 1.0) for q in ids)
    # A smaller share asks a subset of a larger one's queries.
    assert set(q for q in ids if shown_twice(q, 0.1)) <= set(picked)


def test_a_second_opinion_comes_from_someone_else_and_is_never_trained_on(run_dir: Path) -> None:
    app = create_app(run_dir, TOKEN, TASK, second_opinions=1.0)  # every query, twice
    with TestClient(app) as client:

        def next_for(name: str) -> dict:
            response = client.get("/api/next", params={"labeler": name}, headers=AUTH)
            assert response.status_code == 200
            return response.json()

        def post(path: str, query_id: int, who: str, choice: str = "left", seconds: float = 2.0):
            body = {"query_id": query_id, "labeler": who}
            if path == "/api/answer":
                body |= {"choice": choice, "seconds": seconds}
            return client.post(path, json=body, headers=AUTH)

        for query_id in (1, 2, 3):
            assert next_for("Ada")["second_opinion"] is False
            assert post("/api/answer", query_id, "Ada").json()["second_opinion"] is False
        assert next_for("Ada")["query_id"] is None  # nobody can second their own answer
        served = next_for("Bob")
        assert (served["query_id"], served["second_opinion"]) == (1, True)
        assert next_for("Cy")["query_id"] == 2  # Bob holds 1
        stored = post("/api/answer", 1, "Bob", choice="right", seconds=4.0)
        assert stored.status_code == 200 and stored.json()["second_opinion"] is True
        store = store_of(app)
        assert [float(p) for p in store.labeled_pairs().p] == [1.0, 1.0, 1.0]  # firsts only
        assert store.human_seconds() == pytest.approx(3 * 2.0 + 4.0)  # billed all the same
        assert next_for("Bob")["yours"] == {"answers": 1, "median_seconds": 4.0}
        third = post("/api/answer", 1, "Cy")
        assert third.status_code == 409 and "already answered by two people" in third.text
        again = post("/api/answer", 2, "Ada")
        assert again.status_code == 409 and "answered by 'Ada' already" in again.text
        before = label_rows(run_dir)
        assert post("/api/undo", 1, "Bob").status_code == 200  # his second look reopens
        assert label_rows(run_dir) == before  # the first answer is untouched
        assert next_for("Bob")["query_id"] == 1  # his page shows the one he reopened
        assert next_for("Dee")["query_id"] == 3  # and 3, which he held, is free again
        history = store.second.history()
        assert [(h["labeler"], h["p"], h["active"]) for h in history] == [("Bob", 0.0, False)]


def test_without_second_opinions_an_answered_query_is_not_served_again(run_dir: Path) -> None:
    app = create_app(run_dir, TOKEN, TASK)
    with TestClient(app) as client:
        for query_id in (1, 2, 3):
            body = {"query_id": query_id, "choice": "left", "seconds": 1.0, "labeler": "Ada"}
            assert client.post("/api/answer", json=body, headers=AUTH).status_code == 200
        nxt = client.get("/api/next", params={"labeler": "Bob"}, headers=AUTH).json()
        assert nxt["query_id"] is None
        body = {"query_id": 1, "choice": "right", "seconds": 1.0, "labeler": "Bob"}
        refused = client.post("/api/answer", json=body, headers=AUTH)
        assert refused.status_code == 409 and "already answered" in refused.text
        assert store_of(app).second.history() == []


def test_an_undone_answer_is_the_next_query_its_person_sees(client: TestClient) -> None:
    def next_for(name: str) -> int | None:
        return client.get("/api/next", params={"labeler": name}, headers=AUTH).json()["query_id"]

    assert next_for("Ada") == 1
    assert answer(client, 1, "left", labeler="Ada").status_code == 200
    assert next_for("Ada") == 2  # now on screen, and held by her
    undo = client.post("/api/undo", json={"query_id": 1, "labeler": "Ada"}, headers=AUTH)
    assert undo.status_code == 200
    assert next_for("Ada") == 1  # the reopened one, not the one she held
    assert next_for("Bob") == 2  # which is free for someone else again
