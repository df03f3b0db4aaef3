"""Several people on one run: each is served a query of their own, and sees their own count.

When a person's page asks for the next query, the oldest pending human query that nobody else
holds is leased to them for :data:`LEASE_SECONDS`; asking again renews the lease (the page
asks while the clips play and after each answer), so a query stays with the person looking at
it and goes back to the pool when they close the page. Leases live in the page's process
only: they order who sees what, they are not data (an answer is still taken from whoever
gives it first, and the store keeps it).
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable

from gapref.store import PreferenceStore
from gapref.types import Query

LEASE_SECONDS = 120.0
"""How long a query stays with the person it was served to without their page asking again."""


class Leases:
    """Which person holds which pending human query, and until when."""

    def __init__(
        self, seconds: float = LEASE_SECONDS, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.seconds, self.clock = seconds, clock
        self._held: dict[int, tuple[str, float]] = {}  # query id -> (labeler, expiry)
        self._lock = threading.Lock()

    def next_for(self, store: PreferenceStore, labeler: str) -> Query | None:
        """The query ``labeler`` should see: the one they hold, else the oldest pending human
        query nobody holds (now leased to them); None when every pending one is held."""
        now = self.clock()
        with self._lock:
            pending = store.pending(target="human")
            open_ids = {q.id for q in pending}
            self._held = {
                q: held for q, held in self._held.items() if q in open_ids and held[1] > now
            }
            mine = [q for q in pending if self._held.get(q.id, ("", 0.0))[0] == labeler]
            free = [q for q in pending if q.id not in self._held]
            chosen = mine[0] if mine else free[0] if free else None
            if chosen is not None:
                self._held[chosen.id] = (labeler, now + self.seconds)
            return chosen

    def holder(self, query_id: int) -> str | None:
        """Who holds ``query_id`` now (None: nobody)."""
        with self._lock:
            held = self._held.get(query_id)
            return held[0] if held and held[1] > self.clock() else None


def labeler_summary(store: PreferenceStore, labeler: str) -> dict[str, float | int | None]:
    """What the page shows a person of their own work: answers kept and the median seconds
    an answer took them (None before the first)."""
    seconds = [
        float(row["seconds"])  # type: ignore[arg-type]
        for row in store.label_history()
        if row["source"] == "human" and row["labeler"] == labeler and row["active"]
    ]
    median = statistics.median(seconds) if seconds else None
    return {"answers": len(seconds), "median_seconds": median}
