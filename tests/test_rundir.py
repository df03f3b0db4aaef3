"""RunDir: a run folder's files are named and read in one place, and survive a torn write."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gapref.rundir import RunDir


def test_config_round_trips_and_a_broken_one_names_the_file(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    run.write_config({"env": "Hopper-v5", "steps": 10})
    assert run.read_config() == {"env": "Hopper-v5", "steps": 10}
    assert not list(tmp_path.glob(".*.tmp"))  # written whole, nothing left beside it
    run.config.write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"config.json: expected a JSON object"):
        run.read_config()


def test_last_metrics_row_skips_a_torn_line(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    assert run.last_metrics_row() is None
    run.metrics.write_text('{"step": 10}\n{"step": 20, "done": true}\n{"step": 3')
    assert run.last_metrics_row() == {"step": 20, "done": True}


def test_truncate_keeps_rows_up_to_the_step_and_drops_the_done_row(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    run.metrics.write_text(
        "".join(json.dumps(r) + "\n" for r in [{"step": 10}, {"step": 20}, {"step": 30}])
        + json.dumps({"step": 20, "done": True})
        + "\n"
    )
    assert run.truncate_metrics(20) == 2
    assert [r["step"] for r in run.read_metrics()] == [10, 20]
    run.metrics.write_text('{"step": 10}\nnot json\n{"step": 20}\n')
    with pytest.raises(ValueError, match="damaged"):
        run.truncate_metrics(20)


def test_status_is_empty_until_written_whole(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    assert run.read_status() == {}
    run.status.write_text('{"phase": "trai')  # a half-written file from another writer
    assert run.read_status() == {}
    run.write_status(phase="training", env_step=5)
    assert run.read_status() == {"phase": "training", "env_step": 5}


def test_a_folder_is_a_run_once_one_of_its_files_exists(tmp_path: Path) -> None:
    run = RunDir(tmp_path / "r")
    assert not run.is_run()
    run.path.mkdir()
    (run.path / "notes.txt").write_text("mine")
    assert not run.is_run()
    run.checkpoints.mkdir()
    assert run.is_run()


def test_clip_names_come_from_an_int_and_a_side_only(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    assert run.clip(7, "a") == tmp_path / "clips" / "7_a.mp4"
    assert run.clip(7, "../../etc/passwd") == tmp_path / "clips" / "7_b.mp4"
    with pytest.raises(ValueError):
        run.clip("7/../x", "a")  # type: ignore[arg-type]
