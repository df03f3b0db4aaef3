"""The labeling page's answers without HTTP (gapref.web.page): a person's next query and
its clip URLs, the first answer kept and a second refused, a clip not yet rendered, and an
undo that may take back only the person's own answer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi import HTTPException

from gapref.data.store import PreferenceStore
from gapref.rundir import RunDir
from gapref.types import Label, Segment
from gapref.web.page import LabelingPage


def _page(tmp_path: Path, queries: int) -> tuple[LabelingPage, list[int]]:
    rng = np.random.default_rng(0)
    seg = Segment(
        rng.standard_normal((4, 3)).astype(np.float32),
        rng.standard_normal((4, 2)).astype(np.float32),
        np.zeros(4, np.float32),
        np.zeros((4, 5)),
    )
    store = PreferenceStore(tmp_path / "prefs.sqlite")
    a, b = store.add_segments([seg, seg])
    ids = store.add_queries([(a, b)] * queries, round=0)
    return LabelingPage(store, RunDir(tmp_path), "hop", "t/k"), ids


def test_a_person_gets_a_query_with_its_clips_and_the_first_answer_is_kept(
    tmp_path: Path,
) -> None:
    page, (q1, q2) = _page(tmp_path, 2)
    shown = page.next_query("ann")
    assert shown["query_id"] == q1 and shown["task"] == "hop" and shown["pending"] == 2
    assert shown["clip_a"] == f"/clips/{q1}/a?token=t%2Fk" and shown["clips_ready"] is False
    with pytest.raises(HTTPException) as err:
        page.clip(q1, "a")
    assert err.value.status_code == 404 and "not rendered yet" in err.value.detail
    assert page.answer(q1, "left", 3.0, "ann")["stored"]
    with pytest.raises(HTTPException) as err:
        page.answer(q1, "right", 2.0, "bob")
    assert err.value.status_code == 409 and "first answer is kept" in err.value.detail
    assert page.store.active_labels([q1])[q1].p == 1.0
    assert page.status()["label_counts"]["human"] == 1
    with pytest.raises(HTTPException) as err:
        page.answer(999, "left", 1.0, "ann")
    assert err.value.status_code == 404


def test_undo_reopens_only_the_persons_own_answer(tmp_path: Path) -> None:
    page, (q1, q2) = _page(tmp_path, 2)
    page.answer(q1, "equal", 4.0, "ann")
    page.store.answer(q2, Label(p=1.0, source="simulated_human", seconds=5.0))
    with pytest.raises(HTTPException) as err:
        page.undo(q1, "bob")  # another person's answer
    assert err.value.status_code == 409
    with pytest.raises(HTTPException) as err:
        page.undo(q2, "ann")  # not a person's on the page
    assert err.value.status_code == 409
    assert page.undo(q1, "ann") == {"reopened": True, "query_id": q1}
    assert page.next_query("ann")["query_id"] == q1  # their page shows it next
    assert page.store.label_history()  # the undone answer stays as history
