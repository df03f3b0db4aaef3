"""Shared helpers of the benchmarks: machine facts and result files."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def machine() -> dict[str, object]:
    """The machine and the versions a measurement ran with. torch's only where the script
    imported it (the comparisons with Stable-Baselines3): nothing else loads it for this."""
    facts: dict[str, object] = {
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "jax": _version("jax"),
    }
    if "torch" in sys.modules:
        facts["torch"] = _version("torch")
    return facts | {"date": time.strftime("%Y-%m-%d")}


def save(name: str, payload: dict[str, object]) -> Path:
    """Write ``payload`` with the machine's facts to ``results/<name>.json``.

    ``name`` may name a folder under ``results/`` (``grid100k-noise/label_agreement``); the
    folders are made, so a measurement that ran for an hour is not lost at its last line.
    """
    path = RESULTS / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload | {"machine": machine()}, indent=2) + "\n")
    return path
