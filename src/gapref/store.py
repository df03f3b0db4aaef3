"""The preference store: segments, queries and labels in one SQLite file.

This is the one contract between the trainer and the labeling web page, and the only module
that touches SQL. A person's labels are the most precious data of a run, so every label is
committed in its own durable transaction (WAL, ``synchronous=FULL``) before :meth:`answer`
returns, and no label row is ever deleted: :meth:`PreferenceStore.undo` only deactivates it.

Safe with other readers and writers (issue K). SQLite's locks are POSIX advisory locks, which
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

import datetime
import errno
import io
import math
import numbers
import sqlite3
import threading
import time
from collections.abc import Collection, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np

from gapref.types import HUMAN_SOURCES, LABEL_SOURCES, Label, LabeledPairs, Segment

SCHEMA_VERSION = 1
#: Who should answer a query: a person on the web page, or a machine source.
TARGETS = ("human", "machine")
QUERY_STATUSES = ("pending", "answered")
MAX_LABELER_CHARS = 100

_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT)",
    """CREATE TABLE IF NOT EXISTS segments(
        id INTEGER PRIMARY KEY, start_step INT, env_index INT, length INT,
        obs BLOB, act BLOB, true_reward BLOB, sim_state BLOB, created REAL)""",
    """CREATE TABLE IF NOT EXISTS queries(
        id INTEGER PRIMARY KEY, seg1 INT REFERENCES segments, seg2 INT REFERENCES segments,
        round INT, target TEXT, status TEXT CHECK(status IN ('pending', 'answered')),
        created REAL)""",
    """CREATE TABLE IF NOT EXISTS labels(
        id INTEGER PRIMARY KEY, query_id INT REFERENCES queries, p REAL NULL, source TEXT,
        seconds REAL, labeler TEXT, active INT, created REAL)""",
    # At most one active label per query; undone labels stay behind as inactive history.
    "CREATE UNIQUE INDEX IF NOT EXISTS labels_one_active ON labels(query_id) WHERE active = 1",
    "CREATE INDEX IF NOT EXISTS queries_status ON queries(status, target)",
)


class StoreError(Exception):
    """A file that cannot be used as a gapref preference store."""


class UndoRefused(Exception):
    """An undo that would reopen an answer the caller may not take back (the message says why)."""


#: The columns of :meth:`PreferenceStore.label_history`, in order.
HISTORY_COLUMNS = (
    "label_id",
    "query_id",
    "round",
    "target",
    "seg1",
    "seg2",
    "p",
    "source",
    "seconds",
    "labeler",
    "active",
    "created",
    "created_utc",
)


@dataclass(frozen=True)
class Query:
    """One pair of segments to compare ("is ``seg1`` better than ``seg2``?").

    Attributes:
        id: the query's id in the store.
        seg1, seg2: ids of the two segments.
        round: the label round of the training loop that asked it.
        target: who should answer: ``"human"`` or ``"machine"``.
        status: ``"pending"`` or ``"answered"``.
    """

    id: int
    seg1: int
    seg2: int
    round: int
    target: str
    status: str


def _to_blob(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    return buffer.getvalue()


def _from_blob(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(blob), allow_pickle=False)


def _check_choice(name: str, value: object, accepted: Sequence[str]) -> None:
    if value not in accepted:
        raise ValueError(f"{name} {value!r} is not one of the accepted values {list(accepted)}.")


def _is_finite_number(value: object) -> bool:
    # bool is an int subclass, but True as a probability is a caller's mistake.
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _check_label(label: Label) -> None:
    """Raise ValueError naming the first bad field of ``label``, before anything is written."""
    p = label.p
    if p is not None and not (_is_finite_number(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"label p {p!r} is not accepted; pass a number in [0, 1] or None.")
    _check_choice("label source", label.source, LABEL_SOURCES)
    s = label.seconds
    if not (_is_finite_number(s) and s >= 0.0):
        raise ValueError(f"label seconds {s!r} is not accepted; pass a finite number >= 0.")
    if not isinstance(label.labeler, str) or len(label.labeler) > MAX_LABELER_CHARS:
        raise ValueError(
            f"label labeler {label.labeler!r} is not accepted; pass a string of at most "
            f"{MAX_LABELER_CHARS} characters."
        )


def _insert(conn: sqlite3.Connection, sql: str, params: tuple) -> int:
    """Run one INSERT and return the new row's id."""
    row_id = conn.execute(sql, params).lastrowid
    assert row_id is not None  # always set after a successful single-row INSERT
    return int(row_id)


def _as_os_error(err: sqlite3.OperationalError, path: Path) -> OSError | None:
    """SQLite's "disk is full" and I/O errors as the OSError they are; None for others."""
    name = getattr(err, "sqlite_errorname", "")
    if name == "SQLITE_FULL":
        return OSError(errno.ENOSPC, "the disk is full", str(path))
    if name.startswith("SQLITE_IOERR"):
        return OSError(errno.EIO, f"a write failed ({err})", str(path))
    return None


def _query_from_row(row: tuple) -> Query:
    return Query(int(row[0]), int(row[1]), int(row[2]), int(row[3]), str(row[4]), str(row[5]))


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
        self.path = Path(path)
        self.readonly = readonly
        self._lock = threading.Lock()
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a directory; pass a path to a .sqlite file.")
        if readonly and not self.path.is_file():
            raise StoreError(f"{self.path} does not exist; pass the store of a gapref run.")
        if not readonly:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            # Autocommit mode: transactions are opened explicitly by _transaction().
            if readonly:
                self._conn = sqlite3.connect(
                    self.path.resolve().as_uri() + "?mode=ro",
                    uri=True,
                    check_same_thread=False,
                    isolation_level=None,
                    timeout=30.0,
                )
            else:
                self._conn = sqlite3.connect(
                    self.path, check_same_thread=False, isolation_level=None, timeout=30.0
                )
        except sqlite3.Error as err:
            raise StoreError(
                f"{self.path} could not be opened ({err}); pass a readable path."
            ) from err
        try:
            # Checked before any PRAGMA or CREATE, which would write into a foreign file.
            self._check_not_foreign()
            if not readonly:
                self._conn.execute("PRAGMA journal_mode=WAL")
                self._conn.execute("PRAGMA synchronous=FULL")
                self._conn.execute("PRAGMA foreign_keys=ON")
                with self._transaction():
                    for statement in _SCHEMA:
                        self._conn.execute(statement)
                    self._conn.executemany(
                        "INSERT OR IGNORE INTO meta(key, value) VALUES (?, ?)",
                        [("app", "gapref"), ("schema_version", str(SCHEMA_VERSION))],
                    )
            elif "labels" not in self._tables():
                raise self._not_a_store("no labels table")
        except sqlite3.DatabaseError as err:
            self._conn.close()
            raise StoreError(
                f"{self.path} is unreadable or corrupt ({err}); pass a new path or restore "
                "the file from a backup."
            ) from err
        except (StoreError, OSError):
            self._conn.close()
            raise

    def _not_a_store(self, why: str) -> StoreError:
        return StoreError(
            f"{self.path} is not a gapref preference store ({why}); pass a new path or the "
            "store of a gapref run."
        )

    def _check_not_foreign(self) -> None:
        """Refuse a SQLite file made by something else, or by a newer gapref."""
        try:
            tables = self._tables()
        except sqlite3.DatabaseError as err:
            if getattr(err, "sqlite_errorname", "") == "SQLITE_NOTADB":
                raise self._not_a_store("not a SQLite database") from None
            raise
        if not tables:
            return  # A new (or empty) database: nothing to overwrite.
        if "meta" not in tables:
            raise self._not_a_store("no gapref metadata")
        meta = dict(self._conn.execute("SELECT key, value FROM meta").fetchall())
        if meta.get("app") != "gapref":
            raise self._not_a_store("no gapref metadata")
        version = meta.get("schema_version", "")
        if not str(version).isdigit():
            raise self._not_a_store(f"schema_version {version!r} is not a number")
        if int(version) > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} has gapref schema version {version}, newer than the version "
                f"{SCHEMA_VERSION} this gapref reads; open it with a newer gapref."
            )

    def _tables(self) -> set[str]:
        rows = self._conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        return {row[0] for row in rows}

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: committed whole, or rolled back whole (a full disk too).

        A full disk or a failed write is raised as OSError naming the file, the exception the
        rest of gapref answers with "free space, then --resume".
        """
        if self.readonly:
            raise StoreError(f"{self.path} is open read-only; nothing can be written to it.")
        try:
            # IMMEDIATE takes the write lock up front, so a second process (a separate web
            # server) waits instead of failing halfway through a read-then-write.
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
                self._conn.execute("COMMIT")
            except BaseException:
                if self._conn.in_transaction:  # a failed COMMIT leaves it open
                    self._conn.execute("ROLLBACK")
                raise
        except sqlite3.OperationalError as err:
            converted = _as_os_error(err, self.path)
            if converted is None:
                raise
            raise converted from err

    def _require(self, table: str, row_id: int) -> None:
        """Raise KeyError unless ``table`` (segments or queries) has a row ``row_id``."""
        sql = f"SELECT 1 FROM {table} WHERE id = ?"  # table is one of two literals, never input
        if self._conn.execute(sql, (int(row_id),)).fetchone() is None:
            noun = {"segments": "segment", "queries": "query"}[table]
            raise KeyError(f"{noun} id {row_id} is not in the store {self.path}.")

    def close(self) -> None:
        """Close the connection; every write was already committed."""
        with self._lock:
            self._conn.close()

    def __enter__(self) -> PreferenceStore:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ---- segments -------------------------------------------------------------------------

    def add_segments(self, segments: Sequence[Segment]) -> list[int]:
        """Store ``segments`` in one transaction and return their ids, in order.

        Raises:
            ValueError: if a segment's length differs from the segments already stored
                (training stacks them into ``[N, H, ...]`` arrays).
        """
        with self._lock, self._transaction() as conn:
            row = conn.execute("SELECT length FROM segments LIMIT 1").fetchone()
            length = int(row[0]) if row else (segments[0].length if segments else 0)
            ids = []
            for seg in segments:
                if seg.length != length:
                    raise ValueError(
                        f"segment length {seg.length} is not accepted; this store holds "
                        f"segments of length {length}."
                    )
                ids.append(
                    _insert(
                        conn,
                        "INSERT INTO segments(start_step, env_index, length, obs, act, true_reward,"
                        " sim_state, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (
                            int(seg.start_step),
                            int(seg.env_index),
                            seg.length,
                            _to_blob(seg.obs),
                            _to_blob(seg.act),
                            _to_blob(seg.true_reward),
                            _to_blob(seg.sim_state),
                            time.time(),
                        ),
                    )
                )
            return ids

    def add_segment(self, seg: Segment) -> int:
        """Store one segment and return its id."""
        return self.add_segments([seg])[0]

    def segment(self, segment_id: int) -> Segment:
        """Return the stored segment, with its arrays' exact dtypes and shapes."""
        with self._lock:
            row = self._conn.execute(
                "SELECT obs, act, true_reward, sim_state, start_step, env_index FROM segments"
                " WHERE id = ?",
                (int(segment_id),),
            ).fetchone()
        if row is None:
            raise KeyError(f"segment id {segment_id} is not in the store {self.path}.")
        obs, act, true_reward, sim_state = (_from_blob(blob) for blob in row[:4])
        return Segment(obs, act, true_reward, sim_state, int(row[4]), int(row[5]))

    # ---- queries --------------------------------------------------------------------------

    def add_queries(
        self, pairs: Sequence[tuple[int, int]], round: int, target: str = "human"
    ) -> list[int]:
        """Store pending queries for ``pairs`` of segment ids in one transaction.

        Raises:
            ValueError: if ``target`` is not one of :data:`TARGETS`.
            KeyError: if a pair names a segment id that is not in the store.
        """
        _check_choice("query target", target, TARGETS)
        with self._lock, self._transaction() as conn:
            for segment_id in {int(i) for pair in pairs for i in pair}:
                self._require("segments", segment_id)
            now = time.time()
            return [
                _insert(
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

    def query(self, query_id: int) -> Query:
        """Return the query with id ``query_id``."""
        with self._lock:
            row = self._conn.execute(
                "SELECT id, seg1, seg2, round, target, status FROM queries WHERE id = ?",
                (int(query_id),),
            ).fetchone()
        if row is None:
            raise KeyError(f"query id {query_id} is not in the store {self.path}.")
        return _query_from_row(row)

    def pending(self, target: str | None = None) -> list[Query]:
        """Return the pending queries, oldest first, optionally only those for ``target``."""
        sql = "SELECT id, seg1, seg2, round, target, status FROM queries WHERE status = 'pending'"
        params: tuple = ()
        if target is not None:
            _check_choice("query target", target, TARGETS)
            sql, params = sql + " AND target = ?", (target,)
        with self._lock:
            rows = self._conn.execute(sql + " ORDER BY id", params).fetchall()
        return [_query_from_row(row) for row in rows]

    def next_pending(self, target: str = "human") -> Query | None:
        """Return the oldest pending query for ``target``, or None if there is none."""
        _check_choice("query target", target, TARGETS)
        with self._lock:
            row = self._conn.execute(
                "SELECT id, seg1, seg2, round, target, status FROM queries"
                " WHERE status = 'pending' AND target = ? ORDER BY id LIMIT 1",
                (target,),
            ).fetchone()
        return None if row is None else _query_from_row(row)

    def num_queries(self, status: str | None = None) -> int:
        """Return how many queries the store holds, optionally only those with ``status``."""
        params: tuple[str, ...] = ()
        if status is None:
            sql = "SELECT COUNT(*) FROM queries"
        else:
            _check_choice("query status", status, QUERY_STATUSES)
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
        _check_label(label)
        p = None if label.p is None else float(label.p)
        with self._lock, self._transaction() as conn:
            self._require("queries", query_id)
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
            self._require("queries", query_id)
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
        history = []
        for row in rows:
            created = float(row[11])
            utc = datetime.datetime.fromtimestamp(created, tz=datetime.UTC)
            values = (*row[:10], bool(row[10]), created, utc.isoformat(timespec="milliseconds"))
            history.append(dict(zip(HISTORY_COLUMNS, values, strict=True)))
        return history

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
                _check_choice("label source", source, LABEL_SOURCES)
            sql += f" AND l.source IN ({', '.join('?' * len(params))})"
        with self._lock:
            rows = self._conn.execute(sql + " ORDER BY l.id", params).fetchall()
            # Decode each segment once even when several queries share it.
            arrays: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            for segment_id in {int(s) for row in rows for s in row[3:5]}:
                obs, act = self._conn.execute(
                    "SELECT obs, act FROM segments WHERE id = ?", (segment_id,)
                ).fetchone()
                arrays[segment_id] = (_from_blob(obs), _from_blob(act))
        if not rows:
            empty = np.zeros((0, 0, 0), dtype=np.float32)
            return LabeledPairs(
                empty,
                empty,
                empty.copy(),
                empty.copy(),
                np.zeros(0, np.float32),
                np.array([], dtype=str),
                np.zeros(0, np.int64),
            )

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
        """Return the seconds spent on all human-source labels, undone ones included."""
        sources = sorted(HUMAN_SOURCES)
        with self._lock:
            total = self._conn.execute(
                f"SELECT COALESCE(SUM(seconds), 0) FROM labels"
                f" WHERE source IN ({', '.join('?' * len(sources))})",
                sources,
            ).fetchone()[0]
        return float(total)
