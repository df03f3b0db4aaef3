"""The preference store: segments, queries and labels in one SQLite file.

This is the one contract between the trainer and the labeling web page; it and the file
beneath it (:mod:`gapref.data.sqlite_file`: opening, durability, transactions) are all that touch
SQL. A person's labels are the most precious data of a run, so every label is committed in
its own durable transaction (WAL, ``synchronous=FULL``) before :meth:`answer` returns, and no
label row is ever deleted: :meth:`PreferenceStore.undo` only deactivates it.

Safe with other readers and writers. SQLite's locks are POSIX advisory locks, which
belong to the process and are all dropped when *any* descriptor of the file is closed in it
("How To Corrupt An SQLite Database File", section 2.2). A process that lost its locks looks
absent to others: an outside ``sqlite3 prefs.sqlite`` then checkpoints and unlinks the WAL on
close while this process goes on committing into the unlinked file. So nothing here opens the
database file except through SQLite (the file's kind is SQLite's own verdict, not a peek at
its header), and a process keeps one store per run (the trainer hands its store to the page's
thread). Other processes (``gapref label``, ``gapref export``, a notebook, the ``sqlite3``
shell) may open the file at any time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Collection, Iterable, Sequence
from pathlib import Path
from types import TracebackType

import numpy as np

from gapref.data.second_opinions import SecondOpinions
from gapref.data.segment_rows import Segments
from gapref.data.sqlite_file import (
    StoreError as StoreError,  # raised by the file, the store's error
)
from gapref.data.sqlite_file import StoreFile, from_blob, insert_row
from gapref.data.verdicts import Verdicts
from gapref.types import (
    HUMAN_SOURCES,
    LABEL_SOURCES,
    Label,
    LabeledPairs,
    Query,
    Segment,
    check_choice,
    check_label,
    history_entry,
)

#: Who should answer a query: a person on the web page, or a machine source.
TARGETS = ("human", "machine")
QUERY_STATUSES = ("pending", "answered")


class UndoRefused(Exception):
    """An undo that would reopen an answer the caller may not take back (the message says why)."""


class PreferenceStore:
    """Segments, queries and labels of one run, in one SQLite file.

    One instance may be shared by a web server thread and the trainer: every method holds a
    lock for its whole body, so each call sees and leaves a consistent store.
    """

    def __init__(self, path: str | Path, readonly: bool = False) -> None:
        """Create the store at ``path`` (and its parent folder), or open an existing one.

        Args:
            readonly: open an existing store for reading only (``gapref export``): nothing
                is created or written, and a missing file is an error.

        Raises:
            StoreError: if ``path`` holds something that is not a gapref store (never
                overwritten), is unreadable, or has a newer schema than this gapref knows.
        """
        self._file = StoreFile(path, readonly)
        self.path, self.readonly = self._file.path, readonly
        self._conn = self._file.conn
        self._transaction = self._file.transaction
        self._lock = threading.Lock()
        self.second = SecondOpinions(self._file, self._lock)  # gapref.data.second_opinions
        self.verdicts = Verdicts(self._file, self._lock)  # gapref.data.verdicts
        self.segments = Segments(self._file, self._lock)  # gapref.data.segment_rows

    def close(self) -> None:
        """Close the connection; every write was already committed."""
        with self._lock:
            self._file.close()

    def __enter__(self) -> PreferenceStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---- segments (gapref.data.segment_rows) ----------------------------------------------

    def add_segments(self, segments: Sequence[Segment]) -> list[int]:
        """Store ``segments`` in one transaction; their ids, in order (:class:`Segments`)."""
        return self.segments.add_segments(segments)

    def add_segment(self, seg: Segment) -> int:
        """Store one segment and return its id."""
        return self.segments.add_segments([seg])[0]

    def segment(self, segment_id: int) -> Segment:
        """The stored segment, with its arrays' exact dtypes and shapes."""
        return self.segments.segment(segment_id)

    def true_return_differences(self, query_ids: Sequence[int]) -> np.ndarray:
        """Each query's first segment's true return minus its second's (evaluation only)."""
        return self.segments.true_return_differences(query_ids)

    # ---- queries --------------------------------------------------------------------------

    def add_queries(
        self, pairs: Sequence[tuple[int, int]], round: int, target: str = "human"
    ) -> list[int]:
        """Store pending queries for ``pairs`` of segment ids in one transaction.

        Raises:
            ValueError: if ``target`` is not one of :data:`TARGETS`.
            KeyError: if a pair names a segment id that is not in the store.
        """
        check_choice("query target", target, TARGETS)
        with self._lock, self._transaction() as conn:
            for segment_id in {int(i) for pair in pairs for i in pair}:
                self._file.require("segments", segment_id)
            now = time.time()
            return [
                insert_row(
                    conn,
                    "INSERT INTO queries(seg1, seg2, round, target, status, created)"
                    " VALUES (?, ?, ?, ?, 'pending', ?)",
                    (int(seg1), int(seg2), int(round), target, now),
                )
                for seg1, seg2 in pairs
            ]

    def add_query(self, seg1: int, seg2: int, round: int, target: str = "human") -> int:
        """Store one pending query and return its id."""
        return self.add_queries([(seg1, seg2)], round, target)[0]

    def times_asked(self, seg1: int, seg2: int) -> int:
        """How many queries ask about this pair of stored segments (a re-ask adds one)."""
        with self._lock:
            row = self._conn.execute(
                "SELECT COUNT(*) FROM queries WHERE seg1 = ? AND seg2 = ?", (int(seg1), int(seg2))
            ).fetchone()
        return int(row[0])

    def query(self, query_id: int) -> Query:
        """Return the query with id ``query_id``."""
        with self._lock:
            row = self._conn.execute(
                "SELECT id, seg1, seg2, round, target, status FROM queries WHERE id = ?",
                (int(query_id),),
            ).fetchone()
        if row is None:
            raise KeyError(f"query id {query_id} is not in the store {self.path}.")
        return Query.from_row(row)

    def pending(self, target: str | None = None) -> list[Query]:
        """Return the pending queries, oldest first, optionally only those for ``target``."""
        sql = "SELECT id, seg1, seg2, round, target, status FROM queries WHERE status = 'pending'"
        params: tuple = ()
        if target is not None:
            check_choice("query target", target, TARGETS)
            sql, params = sql + " AND target = ?", (target,)
        with self._lock:
            rows = self._conn.execute(sql + " ORDER BY id", params).fetchall()
        return [Query.from_row(row) for row in rows]

    def next_pending(self, target: str = "human") -> Query | None:
        """Return the oldest pending query for ``target``, or None if there is none."""
        check_choice("query target", target, TARGETS)
        with self._lock:
            row = self._conn.execute(
                "SELECT id, seg1, seg2, round, target, status FROM queries"
                " WHERE status = 'pending' AND target = ? ORDER BY id LIMIT 1",
                (target,),
            ).fetchone()
        return None if row is None else Query.from_row(row)

    def num_queries(self, status: str | None = None) -> int:
        """Return how many queries the store holds, optionally only those with ``status``."""
        params: tuple[str, ...] = ()
        if status is None:
            sql = "SELECT COUNT(*) FROM queries"
        else:
            check_choice("query status", status, QUERY_STATUSES)
            sql, params = "SELECT COUNT(*) FROM queries WHERE status = ?", (status,)
        with self._lock:
            return int(self._conn.execute(sql, params).fetchone()[0])

    def num_rounds(self) -> int:
        """Feedback rounds that made queries: the highest round number plus one (0 if none)."""
        with self._lock:
            value = self._conn.execute("SELECT MAX(round) FROM queries").fetchone()[0]
        return 0 if value is None else int(value) + 1

    # ---- labels ---------------------------------------------------------------------------

    def answer(self, query_id: int, label: Label) -> bool:
        """Record ``label`` as the answer to the query, committed before this returns.

        Returns:
            True if the label was stored; False if the query already had an active label
            (the first answer is kept and nothing is written).

        Raises:
            ValueError: if the label is malformed (nothing is written).
            KeyError: if ``query_id`` is not in the store.
        """
        check_label(label)
        p = None if label.p is None else float(label.p)
        with self._lock, self._transaction() as conn:
            self._file.require("queries", query_id)
            if conn.execute(
                "SELECT 1 FROM labels WHERE query_id = ? AND active = 1", (int(query_id),)
            ).fetchone():
                return False
            conn.execute(
                "INSERT INTO labels(query_id, p, source, seconds, labeler, active, created)"
                " VALUES (?, ?, ?, ?, ?, 1, ?)",
                (int(query_id), p, label.source, float(label.seconds), label.labeler, time.time()),
            )
            conn.execute("UPDATE queries SET status = 'answered' WHERE id = ?", (int(query_id),))
            return True

    def active_labels(self, query_ids: Sequence[int]) -> dict[int, Label]:
        """The active label of each of ``query_ids`` that has one (pending ones are absent)."""
        ids = [int(q) for q in query_ids]
        if not ids:
            return {}
        marks = ",".join("?" * len(ids))
        with self._lock:
            rows = self._conn.execute(
                f"SELECT query_id, p, source, seconds, labeler FROM labels "
                f"WHERE active = 1 AND query_id IN ({marks})",
                ids,
            ).fetchall()
        return {
            int(q): Label(p=p, source=src, seconds=float(sec), labeler=who or "")
            for q, p, src, sec, who in rows
        }

    def undo(
        self,
        query_id: int,
        sources: Collection[str] | None = None,
        labeler: str | None = None,
    ) -> bool:
        """Deactivate the query's active label (kept as history) and reopen the query.

        Args:
            sources: undo only a label from one of these sources (the page passes
                ``("human",)``: a machine's or a simulated person's label is not the page's
                to take back); None allows any.
            labeler: undo only a label this labeler gave; None allows anyone's.

        Returns:
            False if the query had no active label to undo.

        Raises:
            KeyError: if ``query_id`` is not in the store.
            UndoRefused: if the active label's source or labeler is not the allowed one
                (nothing is written).
        """
        with self._lock, self._transaction() as conn:
            self._file.require("queries", query_id)
            row = conn.execute(
                "SELECT id, source, labeler FROM labels WHERE query_id = ? AND active = 1",
                (int(query_id),),
            ).fetchone()
            if row is None:
                return False
            label_id, source, who = int(row[0]), str(row[1]), row[2] or ""
            if sources is not None and source not in sources:
                raise UndoRefused(
                    f"query {query_id} was answered by the {source.replace('_', ' ')} teacher, "
                    "not by a person on the labeling page; only a person's own answers can be "
                    "undone."
                )
            if labeler is not None and who != labeler:
                raise UndoRefused(
                    f"query {query_id} was answered by {who!r}, not by {labeler!r}; only the "
                    "person who gave an answer can undo it."
                )
            conn.execute("UPDATE labels SET active = 0 WHERE id = ?", (label_id,))
            conn.execute("UPDATE queries SET status = 'pending' WHERE id = ?", (int(query_id),))
            return True

    def label_history(self) -> list[dict[str, object]]:
        """Every label row ever written, undone ones included, oldest first.

        Each row has the keys of :data:`HISTORY_COLUMNS`. Read in one statement, so it is one
        consistent snapshot even while a trainer and the page write (WAL readers never block
        writers nor see half a transaction).
        """
        with self._lock:
            rows = self._conn.execute(
                "SELECT l.id, l.query_id, q.round, q.target, q.seg1, q.seg2, l.p, l.source,"
                " l.seconds, l.labeler, l.active, l.created FROM labels l"
                " JOIN queries q ON q.id = l.query_id ORDER BY l.id"
            ).fetchall()
        return [history_entry(row) for row in rows]

    def labeled_pairs(self, sources: Iterable[str] | None = None) -> LabeledPairs:
        """Return the trainable labels (active, comparable) in label order.

        Args:
            sources: keep only labels from these sources (see :data:`LABEL_SOURCES`);
                None keeps all.
        """
        sql = (
            "SELECT l.query_id, l.p, l.source, q.seg1, q.seg2 FROM labels l"
            " JOIN queries q ON q.id = l.query_id WHERE l.active = 1 AND l.p IS NOT NULL"
        )
        params: tuple = ()
        if sources is not None:
            params = tuple(sources)
            for source in params:
                check_choice("label source", source, LABEL_SOURCES)
            sql += f" AND l.source IN ({', '.join('?' * len(params))})"
        with self._lock:
            rows = self._conn.execute(sql + " ORDER BY l.id", params).fetchall()
            # Decode each segment once even when several queries share it.
            arrays: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            for segment_id in {int(s) for row in rows for s in row[3:5]}:
                obs, act = self._conn.execute(
                    "SELECT obs, act FROM segments WHERE id = ?", (segment_id,)
                ).fetchone()
                arrays[segment_id] = (from_blob(obs), from_blob(act))
        if not rows:
            return LabeledPairs.empty()

        def stack(column: int, which: int) -> np.ndarray:
            return np.stack([arrays[int(row[column])][which] for row in rows]).astype(np.float32)

        return LabeledPairs(
            obs1=stack(3, 0),
            act1=stack(3, 1),
            obs2=stack(4, 0),
            act2=stack(4, 1),
            p=np.array([row[1] for row in rows], dtype=np.float32),
            sources=np.array([row[2] for row in rows], dtype=str),
            query_ids=np.array([row[0] for row in rows], dtype=np.int64),
        )

    def label_counts(self) -> dict[str, int]:
        """Return the number of active labels per source, "can't compare" ones included.

        Every source in :data:`LABEL_SOURCES` is a key, with 0 where it has no label.
        """
        with self._lock:
            rows = self._conn.execute(
                "SELECT source, COUNT(*) FROM labels WHERE active = 1 GROUP BY source"
            ).fetchall()
        return {source: 0 for source in LABEL_SOURCES} | {str(s): int(n) for s, n in rows}

    def human_seconds(self) -> float:
        """Return the seconds spent on all human-source labels and second opinions, undone
        ones included."""
        sources = sorted(HUMAN_SOURCES)
        with self._lock:
            total = self._conn.execute(
                f"SELECT COALESCE(SUM(seconds), 0) FROM labels"
                f" WHERE source IN ({', '.join('?' * len(sources))})",
                sources,
            ).fetchone()[0]
        return float(total) + self.second.seconds()
