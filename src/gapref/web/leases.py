"""Several people on one run: each is served a query of their own, and sees their own count.

When a person's page asks for the next query, the oldest pending human query that nobody else
holds is leased to them for :data:`LEASE_SECONDS`; asking again renews the lease (the page
asks while the clips play and after each answer), so a query stays with the person looking at
it and goes back to the pool when they close the page. Leases live in the page's process
only: they order who sees what, they are not data (an answer is still taken from whoever
gives it first, and the store keeps it). With ``--second-opinions`` a share of the answered
queries is served once more, to someone other than its first answerer, when no pending query
is free (:mod:`gapref.data.second_opinions`).
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable

from gapref.data.store import PreferenceStore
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

    def next_for(
        self, store: PreferenceStore, labeler: str, second_opinions: float = 0.0
    ) -> tuple[Query | None, bool]:
        """The query ``labeler`` should see, and whether they are its second person.

        The one they hold, else the oldest pending human query nobody holds; when none is
        free, the oldest of the ``second_opinions`` share
        (:func:`gapref.data.second_opinions.shown_twice`) that someone else answered and nobody
        holds. It is leased to them; (None, False) when nothing is
        free. A query waiting for its first answer always goes first: the trainer may be
        waiting for it, and nobody waits for a second opinion.
        """
        now = self.clock()
        with self._lock:
            pending = store.pending(target="human")
            second = [q for q, first in store.second.awaiting(second_opinions) if first != labeler]
            open_ids = {q.id for q in pending} | {q.id for q in second}
            self._held = {
                q: held for q, held in self._held.items() if q in open_ids and held[1] > now
            }
            candidates = [(q, False) for q in pending] + [(q, True) for q in second]
            mine = [c for c in candidates if self._held.get(c[0].id, ("", 0.0))[0] == labeler]
            free = [c for c in candidates if c[0].id not in self._held]
            chosen = mine[0] if mine else free[0] if free else None
            if chosen is None:
                return None, False
            self._held[chosen[0].id] = (labeler, now + self.seconds)
            return chosen

    def give(self, query_id: int, labeler: str) -> None:
        """Lease ``query_id`` to ``labeler`` in place of what they held: the query they just
        reopened by undoing their answer is the one their page shows next."""
        with self._lock:
            self._held = {q: held for q, held in self._held.items() if held[0] != labeler}
            self._held[int(query_id)] = (labeler, self.clock() + self.seconds)

    def holder(self, query_id: int) -> str | None:
        """Who holds ``query_id`` now (None: nobody)."""
        with self._lock:
            held = self._held.get(query_id)
            return held[0] if held and held[1] > self.clock() else None


def labeler_summary(store: PreferenceStore, labeler: str) -> dict[str, float | int | None]:
    """What the page shows a person of their own work: answers kept (second opinions
    included) and the median seconds an answer took them (None before the first)."""
    seconds = store.second.person_seconds(labeler)
    median = statistics.median(seconds) if seconds else None
    return {"answers": len(seconds), "median_seconds": median}
