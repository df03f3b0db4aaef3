"""The benchmarks' result files: where a measurement's figures land."""

from __future__ import annotations

import json
from pathlib import Path
from types import ModuleType

import pytest

from scripts import load_script

_COMMON = Path(__file__).resolve().parent.parent / "benchmarks" / "_common.py"


def _load_common() -> ModuleType:
    return load_script(_COMMON, "benchmarks_common")


def test_save_makes_the_folders_a_result_name_asks_for(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    common = _load_common()
    monkeypatch.setattr(common, "RESULTS", tmp_path / "results")
    path = common.save("grid-new/label_agreement_Hopper-v5", {"runs": [0.9]})
    assert path == tmp_path / "results" / "grid-new" / "label_agreement_Hopper-v5.json"
    saved = json.loads(path.read_text())
    assert saved["runs"] == [0.9]
    assert saved["machine"]["cores"] >= 1
