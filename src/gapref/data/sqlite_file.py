"""The SQLite file under the preference store: opened safely, written durably.

It never writes into a file that is not a gapref store (a foreign SQLite file, or one of a
newer gapref), journals in WAL with ``synchronous=FULL`` so that a committed label survives a
power cut, runs each write as one ``BEGIN IMMEDIATE`` transaction (whole or not at all), and
turns SQLite's full-disk and I/O errors into the OSError the rest of gapref answers with
"free space, then --resume". :class:`gapref.data.store.PreferenceStore` is the only user; the
module docstring there says why nothing else may open the file.
"""

from __future__ import annotations

import errno
import io
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1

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
    # A second person's answer to a query a first person answered (gapref.data.second_opinions):
    # never trained on, kept for agreement; undone ones stay behind inactive, as labels do.
    # Added within schema 1: a gapref that predates it ignores the table.
    """CREATE TABLE IF NOT EXISTS second_opinions(
        id INTEGER PRIMARY KEY, query_id INT REFERENCES queries, p REAL NULL,
        seconds REAL, labeler TEXT, active INT, created REAL)""",
    "CREATE UNIQUE INDEX IF NOT EXISTS second_one_active ON second_opinions(query_id)"
    " WHERE active = 1",
    # The last reward fit's verdict on a label (gapref.data.verdicts), replaced by the next
    # fit's; the label itself is never changed. Added within schema 1, as second opinions.
    """CREATE TABLE IF NOT EXISTS label_verdicts(
        label_id INTEGER PRIMARY KEY REFERENCES labels, verdict TEXT
        CHECK(verdict IN ('trained', 'set aside', 'flipped')), fit INT, created REAL)""",
)


class StoreError(Exception):
    """A file that cannot be used as a gapref preference store."""


def as_os_error(err: sqlite3.OperationalError, path: Path) -> OSError | None:
    """SQLite's "disk is full" and I/O errors as the OSError they are; None for others."""
    name = getattr(err, "sqlite_errorname", "")
    if name == "SQLITE_FULL":
        return OSError(errno.ENOSPC, "the disk is full", str(path))
    if name.startswith("SQLITE_IOERR"):
        return OSError(errno.EIO, f"a write failed ({err})", str(path))
    return None


class StoreFile:
    """One SQLite connection to a store's file, in autocommit mode (transactions explicit)."""

    def __init__(self, path: str | Path, readonly: bool = False) -> None:
        """Open the store's file (creating it and its folder unless ``readonly``); the
        arguments and errors are :class:`gapref.data.store.PreferenceStore`'s."""
        self.path = Path(path)
        self.readonly = readonly
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a directory; pass a path to a .sqlite file.")
        if readonly and not self.path.is_file():
            raise StoreError(f"{self.path} does not exist; pass the store of a gapref run.")
        if not readonly:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            # Autocommit mode: transactions are opened explicitly by transaction().
            if readonly:
                self.conn = sqlite3.connect(
                    self.path.resolve().as_uri() + "?mode=ro",
                    uri=True,
                    check_same_thread=False,
                    isolation_level=None,
                    timeout=30.0,
                )
            else:
                self.conn = sqlite3.connect(
                    self.path, check_same_thread=False, isolation_level=None, timeout=30.0
                )
        except sqlite3.Error as err:
            raise StoreError(
                f"{self.path} could not be opened ({err}); pass a readable path."
            ) from err
        try:
            # Checked before any PRAGMA or CREATE, which would write into a foreign file.
            self.check_not_foreign()
            if not readonly:
                self.conn.execute("PRAGMA journal_mode=WAL")
                self.conn.execute("PRAGMA synchronous=FULL")
                self.conn.execute("PRAGMA foreign_keys=ON")
                with self.transaction():
                    for statement in _SCHEMA:
                        self.conn.execute(statement)
                    self.conn.executemany(
                        "INSERT OR IGNORE INTO meta(key, value) VALUES (?, ?)",
                        [("app", "gapref"), ("schema_version", str(SCHEMA_VERSION))],
                    )
            elif "labels" not in self.tables():
                raise self.not_a_store("no labels table")
        except sqlite3.DatabaseError as err:
            self.conn.close()
            raise StoreError(
                f"{self.path} is unreadable or corrupt ({err}); pass a new path or restore "
                "the file from a backup."
            ) from err
        except (StoreError, OSError):
            self.conn.close()
            raise

    def not_a_store(self, why: str) -> StoreError:
        return StoreError(
            f"{self.path} is not a gapref preference store ({why}); pass a new path or the "
            "store of a gapref run."
        )

    def check_not_foreign(self) -> None:
        """Refuse a SQLite file made by something else, or by a newer gapref."""
        try:
            tables = self.tables()
        except sqlite3.DatabaseError as err:
            if getattr(err, "sqlite_errorname", "") == "SQLITE_NOTADB":
                raise self.not_a_store("not a SQLite database") from None
            raise
        if not tables:
            return  # A new (or empty) database: nothing to overwrite.
        if "meta" not in tables:
            raise self.not_a_store("no gapref metadata")
        meta = dict(self.conn.execute("SELECT key, value FROM meta").fetchall())
        if meta.get("app") != "gapref":
            raise self.not_a_store("no gapref metadata")
        version = meta.get("schema_version", "")
        if not str(version).isdigit():
            raise self.not_a_store(f"schema_version {version!r} is not a number")
        if int(version) > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} has gapref schema version {version}, newer than the version "
                f"{SCHEMA_VERSION} this gapref reads; open it with a newer gapref."
            )

    def tables(self) -> set[str]:
        rows = self.conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
        return {row[0] for row in rows}

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: committed whole, or rolled back whole (a full disk too).

        A full disk or a failed write is raised as OSError naming the file, the exception the
        rest of gapref answers with "free space, then --resume".
        """
        if self.readonly:
            raise StoreError(f"{self.path} is open read-only; nothing can be written to it.")
        try:
            # IMMEDIATE takes the write lock up front, so a second process (a separate web
            # server) waits instead of failing halfway through a read-then-write.
            self.conn.execute("BEGIN IMMEDIATE")
            try:
                yield self.conn
                self.conn.execute("COMMIT")
            except BaseException:
                if self.conn.in_transaction:  # a failed COMMIT leaves it open
                    self.conn.execute("ROLLBACK")
                raise
        except sqlite3.OperationalError as err:
            converted = as_os_error(err, self.path)
            if converted is None:
                raise
            raise converted from err

    def require(self, table: str, row_id: int) -> None:
        """Raise KeyError unless ``table`` (segments or queries) has a row ``row_id``."""
        sql = f"SELECT 1 FROM {table} WHERE id = ?"  # table is one of two literals, never input
        if self.conn.execute(sql, (int(row_id),)).fetchone() is None:
            noun = {"segments": "segment", "queries": "query"}[table]
            raise KeyError(f"{noun} id {row_id} is not in the store {self.path}.")

    def close(self) -> None:
        self.conn.close()


def to_blob(array: np.ndarray) -> bytes:
    """An array as a BLOB (numpy's .npy bytes, no pickle)."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    return buffer.getvalue()


def from_blob(blob: bytes) -> np.ndarray:
    return np.load(io.BytesIO(blob), allow_pickle=False)


def insert_row(conn: sqlite3.Connection, sql: str, params: tuple) -> int:
    """Run one INSERT and return the new row's id."""
    row_id = conn.execute(sql, params).lastrowid
    assert row_id is not None  # always set after a successful single-row INSERT
    return int(row_id)
