"""What the last reward fit did with each label: trained on it, set it aside, or flipped it.

With ``--reward-denoise rime`` a fit trusts some labels, trains on others flipped and leaves
the rest out (:mod:`gapref.preference.denoise`). The label itself is never changed or deleted:
its verdict is written beside it, in its own table, and replaced by the next fit's, so
``gapref export`` shows every answer as given together with what the learner last made of
it. A run without label selection writes no verdicts.

The rows live in the preference store's file, written through the store's connection and
lock (:class:`gapref.data.store.PreferenceStore` owns one :class:`Verdicts` as
``store.verdicts``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Collection, Sequence

from gapref.data.sqlite_file import StoreFile

VERDICTS = ("trained", "set aside", "flipped")
"""A label's verdict: trained on as given, left out of the fit, trained on as its opposite."""


class Verdicts:
    """The last fit's verdict on every label of one store (reached as ``store.verdicts``)."""

    def __init__(self, file: StoreFile, lock: threading.Lock) -> None:
        self._file, self._lock = file, lock

    def present(self) -> bool:
        """Whether the table exists (a store from a gapref before it, opened read-only,
        lacks it)."""
        return "label_verdicts" in self._file.tables()

    def record(self, query_ids: Sequence[int], verdicts: Sequence[str], fit: int) -> None:
        """The verdict of fit ``fit`` on each query's active label, replacing the one before,
        in one transaction.

        Raises:
            ValueError: for a verdict not in :data:`VERDICTS`, or lists of unequal length.
        """
        if len(query_ids) != len(verdicts):
            raise ValueError(f"{len(query_ids)} query ids but {len(verdicts)} verdicts")
        unknown = set(verdicts) - set(VERDICTS)
        if unknown:
            raise ValueError(f"verdicts {sorted(unknown)} are not among {VERDICTS}")
        now = time.time()
        rows = [(v, int(fit), now, int(q)) for q, v in zip(query_ids, verdicts, strict=True)]
        with self._lock, self._file.transaction() as conn:
            conn.executemany(
                "INSERT OR REPLACE INTO label_verdicts(label_id, verdict, fit, created)"
                " SELECT id, ?, ?, ? FROM labels WHERE query_id = ? AND active = 1",
                rows,
            )

    def doubted(self, sources: Collection[str]) -> list[int]:
        """Query ids, oldest first, of the active labels from ``sources`` that the last fit
        to judge them set aside or flipped."""
        with self._lock:
            if not self.present():
                return []
            sources = sorted(sources)
            marks = ",".join("?" * len(sources))
            rows = self._file.conn.execute(
                "SELECT l.query_id FROM label_verdicts v JOIN labels l ON l.id = v.label_id"
                f" WHERE l.active = 1 AND v.verdict != 'trained' AND l.source IN ({marks})"
                " ORDER BY l.query_id",
                tuple(sources),
            ).fetchall()
        return [int(row[0]) for row in rows]

    def by_label(self) -> dict[int, tuple[str, int]]:
        """``{label id: (verdict, fit)}`` for every label a fit has judged."""
        with self._lock:
            if not self.present():
                return {}
            rows = self._file.conn.execute(
                "SELECT label_id, verdict, fit FROM label_verdicts"
            ).fetchall()
        return {int(label): (str(verdict), int(fit)) for label, verdict, fit in rows}
