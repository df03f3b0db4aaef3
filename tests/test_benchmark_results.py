"""The benchmarks' result files: where a measurement's figures land."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import pytest

_COMMON = Path(__file__).resolve().parent.parent / "benchmarks" / "_common.py"


def _load_common() -> ModuleType:
    spec = importlib.util.spec_from_file_location("benchmarks_common", _COMMON)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
