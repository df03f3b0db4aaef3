"""What the labeling page answers, as plain methods over the run's store: the next query of
a person (with its clips' URLs), the run's counts, a clip's file, an answer stored (or a
second opinion), an answer taken back. :func:`gapref.web.app.routes` puts HTTP in front;
a method refuses with the HTTPException the route returns (404, 409), one sentence each."""

from __future__ import annotations

from pathlib import Path
from typing import Any
from urllib.parse import quote

from fastapi import HTTPException

from gapref.data.second_opinions import SecondOpinionRefused, shown_twice
from gapref.data.store import PreferenceStore, UndoRefused
from gapref.rundir import RunDir
from gapref.types import Label
from gapref.web.leases import Leases, labeler_summary

#: What the page's buttons mean as a label's p (probability that the left clip is better);
#: "incomparable" is stored with p None: it cost the person time but is never trained on.
CHOICE_P: dict[str, float | None] = {"left": 1.0, "right": 0.0, "equal": 0.5, "incomparable": None}


def unknown_query(query_id: int) -> HTTPException:
    return HTTPException(
        404, f"query {query_id} is not in this run's store; ask /api/next for a query to label."
    )


class LabelingPage:
    """The page of one run: its store, its run folder (clips, status), the task text, the
    token its clip URLs carry, and the share of answered queries shown to a second person."""

    def __init__(
        self,
        store: PreferenceStore,
        rundir: RunDir,
        task: str,
        token: str,
        second_opinions: float = 0.0,
    ) -> None:
        self.store, self.rundir, self.task = store, rundir, task
        self.token, self.second_opinions = token, second_opinions
        self.leases = Leases()

    def counts(self) -> dict[str, Any]:
        store = self.store
        return {
            "task": self.task,
            "pending": len(store.pending("human")),
            "answered": store.label_counts()["human"],
            "human_seconds": store.human_seconds(),
            "status": self.rundir.read_status(),
        }

    def status(self) -> dict[str, Any]:
        """Label counts, the person's seconds so far and ``status.json``."""
        return self.counts() | {"label_counts": self.store.label_counts()}

    def next_query(self, labeler: str) -> dict[str, Any]:
        """This person's query (:mod:`gapref.web.leases`) and clip URLs, or ``query_id: None``."""
        store = self.store
        query, second = self.leases.next_for(store, labeler, self.second_opinions)
        body = self.counts() | {
            "yours": labeler_summary(store, labeler),
            "second_opinion": second,
        }
        if query is None:
            return {"query_id": None, "clip_a": None, "clip_b": None, "clips_ready": False} | body
        quoted = quote(self.token, safe="")
        clip = self.rundir.clip
        return {
            "query_id": query.id,
            "round": query.round,
            "clip_a": f"/clips/{query.id}/a?token={quoted}",
            "clip_b": f"/clips/{query.id}/b?token={quoted}",
            # The trainer stores a query before rendering its clips: the page waits until true.
            "clips_ready": clip(query.id, "a").is_file() and clip(query.id, "b").is_file(),
        } | body

    def clip(self, query_id: int, side: str) -> Path:
        """The file of the query's first (``a``, left) or second (``b``, right) clip."""
        try:
            self.store.query(query_id)
        except KeyError:
            raise unknown_query(query_id) from None
        path = self.rundir.clip(query_id, side)
        if not path.is_file():
            raise HTTPException(
                404, f"clip {side} of query {query_id} is not rendered yet; try again shortly."
            )
        return path

    def answer(self, query_id: int, choice: str, seconds: float, labeler: str) -> dict[str, Any]:
        """Store the person's answer, committed before this returns; the first answer is
        kept, and a second person's answer to a query shown twice is a second opinion."""
        label = Label(p=CHOICE_P[choice], source="human", seconds=seconds, labeler=labeler)
        try:
            stored = self.store.answer(query_id, label)
        except KeyError:
            raise unknown_query(query_id) from None
        if stored:
            return {"stored": True, "query_id": query_id, "second_opinion": False}
        if not shown_twice(query_id, self.second_opinions):
            raise HTTPException(
                409, f"query {query_id} was already answered; the first answer is kept"
            )
        try:
            self.store.second.add(query_id, label)
        except SecondOpinionRefused as err:
            raise HTTPException(409, str(err)) from None
        return {"stored": True, "query_id": query_id, "second_opinion": True}

    def undo(self, query_id: int, labeler: str) -> dict[str, Any]:
        """Reopen the person's own answer: it stays in the store as inactive history.

        A machine's or a simulated person's label, or another person's answer, is refused
        with 409: the page may take back only what this person gave on it.
        """
        if self.store.second.undo(query_id, labeler):  # their second opinion, if any
            self.leases.give(query_id, labeler)
            return {"reopened": True, "query_id": query_id}
        try:
            reopened = self.store.undo(query_id, sources=("human",), labeler=labeler)
        except KeyError:
            raise unknown_query(query_id) from None
        except UndoRefused as err:
            raise HTTPException(409, str(err)) from None
        if not reopened:
            raise HTTPException(409, f"query {query_id} has no answer to undo.")
        self.leases.give(query_id, labeler)  # their page shows it next
        return {"reopened": True, "query_id": query_id}
