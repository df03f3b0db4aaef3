"""examples/train_from_python.py, the example docs/usage.md shows, runs and says what it should."""

from __future__ import annotations

import csv
from pathlib import Path
from types import ModuleType

import pytest

from gapref.data.store import PreferenceStore
from gapref.metrics import EVAL_MEAN, FEEDBACK_ROUND
from gapref.rundir import read_metrics
from scripts import load_script

ROOT = Path(__file__).parent.parent
EXAMPLE = ROOT / "examples" / "train_from_python.py"


def load_example() -> ModuleType:
    return load_script(EXAMPLE, "train_from_python")


def test_docs_usage_shows_the_example_as_it_is() -> None:
    usage = (ROOT / "docs" / "usage.md").read_text(encoding="utf-8")
    assert EXAMPLE.read_text(encoding="utf-8") in usage, "docs/usage.md and the example differ"


def test_the_example_trains_and_reads_back_its_metrics_and_labels(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    summary = load_example().main(out)

    # Rounds at 400, 800 and 1200 env steps: 20 + 10 + 10 oracle labels, none skipped.
    assert summary.labels == {"oracle": 40}
    rows = read_metrics(out / "metrics.jsonl")
    assert [r["step"] for r in rows if FEEDBACK_ROUND in r] == [400, 800, 1200]
    assert [r["step"] for r in rows if EVAL_MEAN in r] == [600, 1200]
    with PreferenceStore(out / "prefs.sqlite", readonly=True) as store:
        assert len(store.labeled_pairs()) == 40
    with (out / "labels.csv").open(encoding="utf-8", newline="") as file:
        labels = list(csv.DictReader(file))
    assert len(labels) == 40 and {row["source"] for row in labels} == {"oracle"}

    printed = capsys.readouterr().out
    assert "labels by source: {'oracle': 40}" in printed
    assert "40 pairs: obs1 (40, 20, 11)" in printed  # Hopper-v5's 11 observations, H = 20
    assert "step  1200: evaluation return" in printed
