"""A second person's answer to a query someone already answered: how far people agree.

When several people label one run, ``--second-opinions`` asks a share of the answered queries
of one more person (:func:`shown_twice` picks them). Their answer is a *second opinion*: it
is never trained on (the first answer is the label), it costs that person's time (billed
like any answer), and the report sets it against the first answer for each person's
agreement with the others. One query has at most one active second opinion, from someone
other than the first answerer; the second person may undo it, and an undone one stays
behind inactive, as a label does.

The rows live in the preference store's file, in their own table, written through the
store's connection and lock (:class:`gapref.data.store.PreferenceStore` owns one
:class:`SecondOpinions` as ``store.second``).
"""

from __future__ import annotations

import threading
import time

from gapref.data.sqlite_file import StoreFile
from gapref.types import Label, Query, check_label, history_entry

_GOLDEN = 2654435761  # Knuth's multiplicative hash: consecutive ids spread evenly over [0, 1)


def shown_twice(query_id: int, share: float) -> bool:
    """Whether ``query_id`` is among the ``share`` of queries asked of a second person.

    A fixed function of the id, so the trainer, every page process and a restart agree on
    which queries they are, and about ``share`` of any run of consecutive ids are.
    """
    return share > 0.0 and (int(query_id) * _GOLDEN % 2**32) / 2**32 < share


class SecondOpinionRefused(Exception):
    """A second opinion that cannot be stored (the message says why); nothing was written."""


class SecondOpinions:
    """The second opinions of one store (reached as ``store.second``)."""

    def __init__(self, file: StoreFile, lock: threading.Lock) -> None:
        self._file, self._lock = file, lock

    def _present(self) -> bool:
        # A store written by a gapref before second opinions, opened read-only, lacks the table.
        return "second_opinions" in self._file.tables()

    def add(self, query_id: int, label: Label) -> None:
        """Store ``label`` as the second opinion on ``query_id``, committed before this returns.

        Raises:
            KeyError: if ``query_id`` is not in the store.
            ValueError: if the label is malformed.
            SecondOpinionRefused: if the query has no person's answer yet, was answered by
                ``label.labeler``, or already has a second opinion.
        """
        check_label(label)
        p = None if label.p is None else float(label.p)
        with self._lock, self._file.transaction() as conn:
            self._file.require("queries", query_id)
            first = conn.execute(
                "SELECT labeler FROM labels WHERE query_id = ? AND active = 1 AND source = 'human'",
                (int(query_id),),
            ).fetchone()
            if first is None:
                raise SecondOpinionRefused(
                    f"query {query_id} has no person's answer to set a second opinion beside; "
                    "ask /api/next for a query to label."
                )
            if (first[0] or "") == label.labeler:
                raise SecondOpinionRefused(
                    f"query {query_id} was answered by {label.labeler!r} already; a second "
                    "opinion must come from someone else."
                )
            if conn.execute(
                "SELECT 1 FROM second_opinions WHERE query_id = ? AND active = 1",
                (int(query_id),),
            ).fetchone():
                raise SecondOpinionRefused(
                    f"query {query_id} was already answered by two people; the first two "
                    "answers are kept."
                )
            conn.execute(
                "INSERT INTO second_opinions(query_id, p, seconds, labeler, active, created)"
                " VALUES (?, ?, ?, ?, 1, ?)",
                (int(query_id), p, float(label.seconds), label.labeler, time.time()),
            )

    def undo(self, query_id: int, labeler: str) -> bool:
        """Deactivate ``labeler``'s active second opinion on ``query_id``; False if none."""
        with self._lock, self._file.transaction() as conn:
            cursor = conn.execute(
                "UPDATE second_opinions SET active = 0"
                " WHERE query_id = ? AND labeler = ? AND active = 1",
                (int(query_id), labeler),
            )
            return cursor.rowcount > 0

    def awaiting(self, share: float) -> list[tuple[Query, str]]:
        """Answered human queries among ``share`` (:func:`shown_twice`) with a comparable
        first answer from a person and no second opinion yet, oldest first, each with the
        first answerer's name."""
        if share <= 0.0:
            return []
        with self._lock:
            rows = self._conn_rows(
                "SELECT q.id, q.seg1, q.seg2, q.round, q.target, q.status, l.labeler"
                " FROM queries q JOIN labels l ON l.query_id = q.id AND l.active = 1"
                " WHERE q.target = 'human' AND l.source = 'human' AND l.p IS NOT NULL"
                " AND NOT EXISTS (SELECT 1 FROM second_opinions s"
                " WHERE s.query_id = q.id AND s.active = 1) ORDER BY q.id"
            )
        chosen = [row for row in rows if shown_twice(row[0], share)]
        return [(Query.from_row(row[:6]), row[6] or "") for row in chosen]

    def history(self) -> list[dict[str, object]]:
        """Every second opinion, undone ones included, oldest first: query_id, p, seconds,
        labeler, active, and the query's active first answer (first_p, first_labeler; None
        when it was undone since)."""
        with self._lock:
            rows = self._conn_rows(
                "SELECT s.query_id, s.p, s.seconds, s.labeler, s.active, l.p, l.labeler"
                " FROM second_opinions s LEFT JOIN labels l"
                " ON l.query_id = s.query_id AND l.active = 1 ORDER BY s.id"
            )
        keys = ("query_id", "p", "seconds", "labeler", "active", "first_p", "first_labeler")
        return [dict(zip(keys, row, strict=True)) | {"active": bool(row[4])} for row in rows]

    def with_labels(self) -> list[dict[str, object]]:
        """Every label row (:meth:`PreferenceStore.label_history`'s keys) and every second
        opinion (``label_id`` None, source ``human``), oldest first, each with
        ``second_opinion`` true or false and ``verdict``, what the last reward fit did with
        the label (:mod:`gapref.data.verdicts`; empty if no fit judged it); read in one
        statement, so one consistent snapshot."""
        with self._lock:
            tables = self._file.tables()
            verdict = "v.verdict" if "label_verdicts" in tables else "NULL"
            joined = " LEFT JOIN label_verdicts v ON v.label_id = l.id" if "v." in verdict else ""
            labels = (
                "SELECT l.id, l.query_id, q.round, q.target, q.seg1, q.seg2, l.p, l.source,"
                f" l.seconds, l.labeler, l.active, l.created, 0, {verdict} FROM labels l"
                f" JOIN queries q ON q.id = l.query_id{joined}"
            )
            seconds = (
                "SELECT NULL, s.query_id, q.round, q.target, q.seg1, q.seg2, s.p, 'human',"
                " s.seconds, s.labeler, s.active, s.created, 1, NULL FROM second_opinions s"
                " JOIN queries q ON q.id = s.query_id"
            )
            if "second_opinions" in tables:
                sql = f"{labels} UNION ALL {seconds} ORDER BY 12, 13, 1"
            else:
                sql = f"{labels} ORDER BY l.id"
            rows = self._file.conn.execute(sql).fetchall()
        return [
            history_entry(row[:12]) | {"second_opinion": bool(row[12]), "verdict": row[13] or ""}
            for row in rows
        ]

    def person_seconds(self, labeler: str) -> list[float]:
        """The seconds each active answer of ``labeler`` on the page took, their labels and
        their second opinions alike (what the page shows them of their own pace)."""
        with self._lock:
            rows = self._file.conn.execute(
                "SELECT seconds FROM labels WHERE source = 'human' AND labeler = ? AND active = 1",
                (labeler,),
            ).fetchall()
            if self._present():
                rows += self._file.conn.execute(
                    "SELECT seconds FROM second_opinions WHERE labeler = ? AND active = 1",
                    (labeler,),
                ).fetchall()
        return [float(row[0]) for row in rows]

    def seconds(self) -> float:
        """Seconds people spent on second opinions, undone ones included."""
        with self._lock:
            rows = self._conn_rows("SELECT COALESCE(SUM(seconds), 0) FROM second_opinions")
        return float(rows[0][0]) if rows else 0.0

    def _conn_rows(self, sql: str) -> list[tuple]:
        if not self._present():
            return []
        return list(self._file.conn.execute(sql).fetchall())
