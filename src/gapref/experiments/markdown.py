"""Markdown for people to read: durations, table cells and tables (a run's report, a grid's
tables)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any


def format_duration(seconds: float) -> str:
    """A duration for a person to read: ``"0 s"``, ``"1 min 15 s"``, ``"1 h 2 min"``.

    Below an hour it is shown to the second; from an hour on, to the minute (seconds would
    be noise in a bill of hours).

    Raises:
        ValueError: if ``seconds`` is negative or not finite.
    """
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"A duration must be a finite number of seconds >= 0, got {seconds!r}.")
    whole = round(seconds)
    if whole < 60:
        return f"{whole} s"
    if whole < 3600:
        minutes, secs = divmod(whole, 60)
        return f"{minutes} min {secs} s"
    hours, minutes = divmod(round(seconds / 60), 60)
    return f"{hours} h {minutes} min"


def _cell(value: Any) -> str:
    """A value as a Markdown table cell: JSON for non-strings, pipes escaped."""
    text = value if isinstance(value, str) else json.dumps(value)
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    lines += ["| " + " | ".join(_cell(value) for value in row) + " |" for row in rows]
    return lines
