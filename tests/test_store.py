"""Tests for the SQLite preference store: round-trips, label life cycle, safety, durability."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import textwrap
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gapref.data.store import PreferenceStore, Query, StoreError
from gapref.types import Label, Segment

H, OBS, ACT, STATE = 5, 3, 2, 4  # segment length and sizes


def make_segment(rng: np.random.Generator, start_step: int = 0, env_index: int = 0) -> Segment:
    return Segment(
        obs=rng.standard_normal((H, OBS)).astype(np.float32),
        act=rng.uniform(-1, 1, (H, ACT)).astype(np.float32),
        true_reward=rng.standard_normal(H).astype(np.float32),
        sim_state=rng.standard_normal((H, STATE)),  # float64, as MuJoCo saves it
        start_step=start_step,
        env_index=env_index,
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def store(tmp_path: Path) -> Iterator[PreferenceStore]:
    with PreferenceStore(tmp_path / "run" / "prefs.sqlite") as s:
        yield s


def add_pair(store: PreferenceStore, rng: np.random.Generator) -> tuple[int, int, int]:
    """Store two segments and one human query between them; return (seg1, seg2, query)."""
    seg1, seg2 = store.add_segments([make_segment(rng), make_segment(rng)])
    return seg1, seg2, store.add_query(seg1, seg2, round=0)


def label_rows(path: Path) -> list[tuple]:
    with sqlite3.connect(path) as conn:
        return conn.execute("SELECT * FROM labels ORDER BY id").fetchall()


def test_segment_round_trip_is_exact(store: PreferenceStore, rng: np.random.Generator) -> None:
    original = make_segment(rng, start_step=1234, env_index=3)
    back = store.segment(store.add_segment(original))
    for name in ("obs", "act", "true_reward", "sim_state"):
        a, b = getattr(original, name), getattr(back, name)
        assert b.dtype == a.dtype and b.shape == a.shape, name
        np.testing.assert_array_equal(b, a)
    assert back.sim_state.dtype == np.float64
    assert (back.start_step, back.env_index) == (1234, 3)


def test_unknown_segment_and_wrong_length(store: PreferenceStore, rng: np.random.Generator) -> None:
    with pytest.raises(KeyError, match="segment id 99"):
        store.segment(99)
    with pytest.raises(KeyError, match="segment id 42"):
        store.add_queries([(42, 43)], round=0)
    store.add_segment(make_segment(rng))
    short = Segment(
        np.zeros((2, OBS), np.float32),
        np.zeros((2, ACT), np.float32),
        np.zeros(2, np.float32),
        np.zeros((2, STATE)),
    )
    with pytest.raises(ValueError, match="length 2"):
        store.add_segment(short)


def test_queries_and_pending_order(store: PreferenceStore, rng: np.random.Generator) -> None:
    ids = store.add_segments([make_segment(rng) for _ in range(4)])
    q_human = store.add_queries([(ids[0], ids[1]), (ids[2], ids[3])], round=1)
    q_machine = store.add_query(ids[1], ids[2], round=1, target="machine")
    assert store.query(q_human[0]) == Query(q_human[0], ids[0], ids[1], 1, "human", "pending")
    assert [q.id for q in store.pending()] == [*q_human, q_machine]
    assert [q.id for q in store.pending("machine")] == [q_machine]
    first = store.next_pending()
    assert first is not None and first.id == q_human[0]
    assert store.num_queries() == 3 and store.num_queries("answered") == 0
    with pytest.raises(ValueError, match="'robot'"):
        store.add_query(ids[0], ids[1], round=1, target="robot")
    with pytest.raises(KeyError, match="query id 77"):
        store.query(77)


def test_answer_gives_labeled_pair(store: PreferenceStore, rng: np.random.Generator) -> None:
    seg1, seg2, q = add_pair(store, rng)
    assert store.answer(q, Label(p=1.0, source="human", seconds=2.5, labeler="ann"))
    assert store.query(q).status == "answered"
    assert store.next_pending() is None
    pairs = store.labeled_pairs()
    assert len(pairs) == 1
    assert pairs.p.dtype == np.float32 and pairs.p.tolist() == [1.0]
    assert pairs.sources.tolist() == ["human"]
    assert pairs.query_ids.dtype == np.int64 and pairs.query_ids.tolist() == [q]
    assert pairs.obs1.shape == (1, H, OBS) and pairs.act2.shape == (1, H, ACT)
    assert pairs.obs1.dtype == np.float32
    np.testing.assert_array_equal(pairs.obs1[0], store.segment(seg1).obs)
    np.testing.assert_array_equal(pairs.act1[0], store.segment(seg1).act)
    np.testing.assert_array_equal(pairs.obs2[0], store.segment(seg2).obs)
    np.testing.assert_array_equal(pairs.act2[0], store.segment(seg2).act)
    assert len(store.labeled_pairs(sources=["oracle"])) == 0
    assert len(store.labeled_pairs(sources=["oracle", "human"])) == 1


def test_empty_labeled_pairs(store: PreferenceStore) -> None:
    pairs = store.labeled_pairs()
    assert len(pairs) == 0 and pairs.obs1.shape[0] == 0 and pairs.query_ids.dtype == np.int64


def test_double_answer_keeps_first(store: PreferenceStore, rng: np.random.Generator) -> None:
    _, _, q = add_pair(store, rng)
    assert store.answer(q, Label(p=0.0, source="human", seconds=1.0))
    assert not store.answer(q, Label(p=1.0, source="human", seconds=4.0))
    assert store.labeled_pairs().p.tolist() == [0.0]
    assert len(label_rows(store.path)) == 1
    assert store.human_seconds() == pytest.approx(1.0)


def test_undo_reopens_and_keeps_history(store: PreferenceStore, rng: np.random.Generator) -> None:
    _, _, q = add_pair(store, rng)
    assert not store.undo(q)  # nothing to undo yet
    store.answer(q, Label(p=1.0, source="human", seconds=3.0))
    assert store.undo(q)
    assert store.query(q).status == "pending"
    assert store.next_pending() == store.query(q)
    assert len(store.labeled_pairs()) == 0
    assert store.label_counts()["human"] == 0
    assert store.human_seconds() == pytest.approx(3.0)  # time spent is spent
    assert not store.undo(q)
    assert store.answer(q, Label(p=0.5, source="human", seconds=2.0))
    assert store.labeled_pairs().p.tolist() == [0.5]
    assert store.human_seconds() == pytest.approx(5.0)
    assert len(label_rows(store.path)) == 2  # the undone label is still a row
    with pytest.raises(KeyError, match="query id 999"):
        store.undo(999)


def test_incomparable_is_counted_not_trained(
    store: PreferenceStore, rng: np.random.Generator
) -> None:
    _, _, q1 = add_pair(store, rng)
    _, _, q2 = add_pair(store, rng)
    store.answer(q1, Label(p=None, source="human", seconds=7.0))
    store.answer(q2, Label(p=0.3, source="discriminator"))
    counts = store.label_counts()
    assert counts["human"] == 1 and counts["discriminator"] == 1 and counts["oracle"] == 0
    pairs = store.labeled_pairs()
    assert pairs.query_ids.tolist() == [q2] and pairs.sources.tolist() == ["discriminator"]
    assert store.human_seconds() == pytest.approx(7.0)
    assert store.query(q1).status == "answered"


@pytest.mark.parametrize(
    ("label", "match"),
    [
        (Label(p=1.5, source="human"), "1.5"),
        (Label(p=float("nan"), source="human"), "nan"),
        (Label(p=1.0, source="bob"), "'bob'"),
        (Label(p=1.0, source="human", seconds=-1.0), "-1.0"),
        (Label(p=1.0, source="human", labeler="x" * 101), "100 characters"),
    ],
)
def test_invalid_label_writes_nothing(
    store: PreferenceStore, rng: np.random.Generator, label: Label, match: str
) -> None:
    _, _, q = add_pair(store, rng)
    with pytest.raises(ValueError, match=match):
        store.answer(q, label)
    assert label_rows(store.path) == []
    assert store.query(q).status == "pending"
    assert store.label_counts() == {s: 0 for s in store.label_counts()}


def test_unknown_query_answer_raises(store: PreferenceStore) -> None:
    with pytest.raises(KeyError, match="query id 5"):
        store.answer(5, Label(p=1.0, source="human"))
    assert label_rows(store.path) == []


def test_text_file_is_refused_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "prefs.sqlite"
    path.write_text("my notes, not a database\n")
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not a gapref preference store"):
        PreferenceStore(path)
    assert path.read_bytes() == before


def test_foreign_sqlite_is_refused_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "other.db"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE customers(id INTEGER PRIMARY KEY, name TEXT)")
    conn.execute("INSERT INTO customers(name) VALUES ('ada')")
    conn.commit()
    conn.close()
    before = path.read_bytes()
    with pytest.raises(StoreError, match="no gapref metadata"):
        PreferenceStore(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.db"]


def test_corrupt_sqlite_is_refused_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "prefs.sqlite"
    path.write_bytes(b"SQLite format 3\x00" + bytes(range(256)) * 16)
    before = path.read_bytes()
    with pytest.raises(StoreError, match="prefs.sqlite"):
        PreferenceStore(path)
    assert path.read_bytes() == before


def test_threads_share_one_store(store: PreferenceStore, rng: np.random.Generator) -> None:
    seg1, seg2 = store.add_segments([make_segment(rng), make_segment(rng)])
    queries = store.add_queries([(seg1, seg2)] * 40, round=0)
    stored: list[bool] = []

    def answer_all() -> None:
        # Both threads race for every query: exactly one answer per query must win.
        stored.extend(store.answer(q, Label(p=1.0, source="oracle")) for q in queries)

    threads = [threading.Thread(target=answer_all) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sum(stored) == len(queries) and len(stored) == 2 * len(queries)
    assert store.label_counts()["oracle"] == len(queries)
    assert store.num_queries("answered") == len(queries)


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "prefs.sqlite"
    PreferenceStore(path).close()
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE meta SET value = '2' WHERE key = 'schema_version'")
    with pytest.raises(StoreError, match="schema version 2"):
        PreferenceStore(path)


def test_reopen_keeps_everything(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "prefs.sqlite"
    with PreferenceStore(path) as store:
        seg1, seg2, q = add_pair(store, rng)
        q2 = store.add_query(seg2, seg1, round=1, target="machine")
        store.answer(q, Label(p=1.0, source="simulated_human", seconds=4.0))
        obs = store.segment(seg1).obs
    with PreferenceStore(path) as store:
        np.testing.assert_array_equal(store.segment(seg1).obs, obs)
        assert store.query(q).status == "answered"
        assert [x.id for x in store.pending()] == [q2]
        assert store.labeled_pairs().query_ids.tolist() == [q]
        assert store.human_seconds() == pytest.approx(4.0)
        assert store.num_queries() == 2


def test_label_survives_a_crash(tmp_path: Path, rng: np.random.Generator) -> None:
    path = tmp_path / "prefs.sqlite"
    with PreferenceStore(path) as store:
        _, _, q = add_pair(store, rng)
    child = textwrap.dedent(f"""
        import os
        from gapref.data.store import PreferenceStore
        from gapref.types import Label
        store = PreferenceStore({str(path)!r})
        assert store.answer({q}, Label(p=0.0, source="human", seconds=1.5, labeler="ann"))
        os._exit(0)  # no close, no cleanup: as if the process were killed
    """)
    result = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    with PreferenceStore(path) as store:
        assert store.query(q).status == "answered"
        assert store.labeled_pairs().p.tolist() == [0.0]
        assert store.human_seconds() == pytest.approx(1.5)


OUTSIDE_READER = """
import sqlite3, sys
path = sys.argv[1]
for uri in (f"file:{path}?mode=ro", f"file:{path}?mode=rw"):
    conn = sqlite3.connect(uri, uri=True)
    conn.execute("SELECT COUNT(*) FROM labels").fetchone()
    conn.close()  # it must not believe it is the last connection and remove the WAL
"""


def test_an_outside_reader_beside_two_stores_of_one_process_loses_no_label(
    tmp_path: Path, rng: np.random.Generator
) -> None:
    # The trainer and its page's thread each held the store; an outside reader's close
    # then checkpointed and unlinked the WAL that the trainer went on committing into.
    path = tmp_path / "prefs.sqlite"
    with PreferenceStore(path) as store:
        seg1, seg2 = store.add_segments([make_segment(rng), make_segment(rng)])
        queries = store.add_queries([(seg1, seg2)] * 6, round=0)
    child = textwrap.dedent(f"""
        import os, subprocess, sys
        from gapref.data.store import PreferenceStore
        from gapref.types import Label
        trainer = PreferenceStore({str(path)!r})
        page = PreferenceStore({str(path)!r})  # the labeling page's thread, same process
        for i, q in enumerate({queries!r}):
            reader = subprocess.run([sys.executable, "-c", {OUTSIDE_READER!r}, {str(path)!r}])
            assert reader.returncode == 0
            store = trainer if i % 2 else page
            assert store.answer(q, Label(p=1.0, source="human", seconds=1.0, labeler="ann"))
        os._exit(0)  # as if killed: no close, no checkpoint
    """)
    result = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert len(label_rows(path)) == len(queries)
