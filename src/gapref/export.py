"""``gapref export RUN OUT``: a run's labels as JSON Lines or CSV, safe while the run trains.

Every label, undone ones too, and every second opinion (a second person's answer to a query,
``--second-opinions``; column ``second_opinion`` true, never trained on). Column ``verdict``
says what the last reward fit did with a label: ``trained``, ``set aside`` or ``flipped``
(``--reward-denoise rime``), empty where no fit judged it (:mod:`gapref.data.verdicts`).
The store is opened read-only and read in one statement (``store.second.with_labels()``), so
the copy is one consistent snapshot and the trainer, the page and their WAL are untouched.
OUT is written to a temporary file beside it and renamed over: a reader never sees half a
file.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from gapref.data.store import PreferenceStore
from gapref.errors import ConfigError
from gapref.rundir import PREFS, RunDir
from gapref.types import HISTORY_COLUMNS

FORMATS = ("jsonl", "csv")
#: The columns of an export: a label's history columns, whether it is a second opinion, and
#: what the last reward fit did with it (trained, set aside, flipped; empty: never judged).
EXPORT_COLUMNS = (*HISTORY_COLUMNS, "second_opinion", "verdict")
_SUFFIXES = {".jsonl": "jsonl", ".csv": "csv"}


@dataclass(frozen=True)
class ExportConfig:
    """Copy a run's labels to a file, safe while the run trains (no need to open the store)."""

    run: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="RUN")]
    """Run directory of a gapref train run (finished or still training)."""
    out: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="OUT")]
    """File to write: every label with its query, segments' ids, source, seconds, labeler, time."""
    format: str = "auto"
    """jsonl (JSON Lines), csv, or auto: from OUT's suffix (.jsonl or .csv)."""
    overwrite: bool = False
    """Replace OUT if it exists (it is replaced whole, never half-written)."""


@dataclass(frozen=True)
class ExportSummary:
    """What an export wrote to ``path``: ``labels`` label rows, ``active`` of them not
    undone, and ``second_opinions`` rows."""

    path: Path
    labels: int
    active: int
    second_opinions: int = 0


def export_format(out: Path, fmt: str) -> str:
    """The format to write ``out`` in: ``fmt``, or from ``out``'s suffix when it is ``auto``.

    Raises:
        ConfigError: if ``fmt`` is not accepted or the suffix names no format.
    """
    if fmt != "auto" and fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not accepted; use jsonl, csv or auto.")
    if fmt != "auto":
        return fmt
    try:
        return _SUFFIXES[out.suffix.lower()]
    except KeyError:
        raise ConfigError(
            f"the format of {out} cannot be told from its suffix {out.suffix or '(none)'!r}; "
            "name it .jsonl or .csv, or pass --format jsonl or --format csv."
        ) from None


def check_export(run: Path, out: Path, fmt: str, overwrite: bool) -> str:
    """Refuse a bad export in one sentence (ConfigError) before anything is read or written.

    Returns the format to write.
    """
    if not run.is_dir():
        raise ConfigError(f"run directory {run} does not exist; pass the --out of a gapref run.")
    if not RunDir(run).prefs.is_file():
        raise ConfigError(f"{run} holds no {PREFS}; pass the directory of a gapref run.")
    if out.is_dir():
        raise ConfigError(f"{out} is a directory; pass a file path such as {out / 'labels.csv'}.")
    resolved = export_format(out, fmt)
    if not out.parent.is_dir():
        raise ConfigError(f"the folder {out.parent} does not exist; create it or pass another OUT.")
    if out.exists() and not overwrite:
        raise ConfigError(f"{out} exists; pass --overwrite to replace it.")
    if out.resolve().name.startswith(PREFS):
        raise ConfigError(f"{out} would replace a store; pass another OUT.")
    return resolved


def export_labels(run: Path, out: Path, fmt: str) -> ExportSummary:
    """Write every label of ``run`` (undone ones too, ``active`` false) to ``out`` in ``fmt``.

    Raises:
        StoreError: if ``run/prefs.sqlite`` is not a gapref store.
        OSError: if ``out`` cannot be written (nothing is left behind).
    """
    with PreferenceStore(RunDir(run).prefs, readonly=True) as store:
        rows = store.second.with_labels()
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        with tmp.open("w", encoding="utf-8", newline="") as file:
            if fmt == "csv":
                writer = csv.DictWriter(file, fieldnames=EXPORT_COLUMNS)
                writer.writeheader()
                writer.writerows(rows)  # None (an "incomparable" answer's p) is an empty cell
            else:
                file.writelines(json.dumps(row) + "\n" for row in rows)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    labels = [row for row in rows if not row["second_opinion"]]
    return ExportSummary(
        out, len(labels), sum(bool(row["active"]) for row in labels), len(rows) - len(labels)
    )
