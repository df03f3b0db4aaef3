"""Who labeled a run on the labeling page: a row per person for the report's table.

Read after training through a read-only store: each person's answers kept and undone, the
median seconds an answer took them, their share of the people's answers, their second looks
(``--second-opinions``) and their agreement with the others on the pairs two people answered.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from gapref.data.store import PreferenceStore
from gapref.rundir import RunDir


def percent(part: float, whole: float) -> str:
    """``part`` of ``whole`` as a percentage with one decimal (the report's tables)."""
    return f"{part / whole:.1%}" if whole else "n/a (no labels yet)"


def labeler_rows(run_dir: Path) -> list[tuple[str, int, int, str, str, int, str]]:
    """Per person who answered on the labeling page: (name, answers kept, answers undone,
    median seconds an answer, share of the people's answers, second looks kept, agreement),
    most answers first; [] if nobody did (or the run has no store). Read through a
    read-only store, after training.

    A second look is a person's answer to a query someone else answered first
    (``--second-opinions``); agreement is the share of the pairs shown to this person and
    another where both gave the same answer (both comparable), "–" where there were none.
    """
    prefs = RunDir(run_dir).prefs
    if not prefs.is_file():
        return []
    with PreferenceStore(prefs, readonly=True) as store:
        history = [row for row in store.label_history() if row["source"] == "human"]
        second_looks = [row for row in store.second.history() if row["active"]]
    people: dict[str, list[dict[str, Any]]] = {}
    for row in history:
        people.setdefault(str(row["labeler"]) or "(no name)", []).append(row)
    looks: dict[str, int] = {}
    both: dict[str, list[bool]] = {}  # person -> same answer as the other, per shared pair
    for row in second_looks:
        looks[str(row["labeler"])] = looks.get(str(row["labeler"]), 0) + 1
        people.setdefault(str(row["labeler"]), [])
        if row["p"] is None or row["first_p"] is None:
            continue
        same = row["p"] == row["first_p"]
        for name in (str(row["labeler"]), str(row["first_labeler"]) or "(no name)"):
            both.setdefault(name, []).append(same)
    kept_total = sum(1 for row in history if row["active"])
    table = []
    for name, answers in people.items():
        kept = [row for row in answers if row["active"]]
        seconds = float(np.median([float(row["seconds"]) for row in kept])) if kept else math.nan
        share = percent(len(kept), kept_total) if kept_total else "–"
        shown = f"{seconds:.1f}" if kept else "–"
        agreed = both.get(name, [])
        agreement = (
            f"{sum(agreed)}/{len(agreed)} ({percent(sum(agreed), len(agreed))})" if agreed else "–"
        )
        undone = len(answers) - len(kept)
        table.append(
            (
                name,
                len(kept),
                undone,
                shown,
                share,
                looks.get(name, 0),
                agreement,
            )
        )
    return sorted(table, key=lambda row: -row[1])
