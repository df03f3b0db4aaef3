"""Shared helpers of the benchmarks: machine facts and result files."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import torch

RESULTS = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, object]:
    return {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }


def save(name: str, payload: dict[str, object]) -> Path:
    """Write ``payload`` with the machine's facts to ``results/<name>.json``.

    ``name`` may name a folder under ``results/`` (``grid100k-noise/label_agreement``); the
    folders are made, so a measurement that ran for an hour is not lost at its last line.
    """
    path = RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload | {"machine": machine()}, indent=2) + "\n")
    return path
