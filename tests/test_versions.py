"""A run's versions.json: what it started on, and which of those changed on a resume."""

from __future__ import annotations

import re
from importlib import metadata
from pathlib import Path

from gapref.rundir import RunDir
from gapref.versions import PACKAGES, changed_versions, installed_versions


def test_installed_versions_name_the_simulator_and_the_learner() -> None:
    versions = installed_versions()
    assert (
        set(PACKAGES) | {"python"} <= set(versions) <= set(PACKAGES) | {"python", "gapref_commit"}
    )
    if "gapref_commit" in versions:  # imported from a git checkout
        assert re.fullmatch(r"[0-9a-f]{40}(\+changes)?", versions["gapref_commit"])
    assert versions["mujoco"] == metadata.version("mujoco")
    assert versions["jax"] == metadata.version("jax")


def test_only_a_recorded_version_that_differs_is_a_change() -> None:
    now = {"python": "3.11.7", "mujoco": "4.2.0", "jax": "0.10.2", "numpy": "2.4.6"}
    recorded = {"python": "3.11.7", "mujoco": "4.0.1", "jax": "0.10.2"}  # no numpy: older run
    assert changed_versions(recorded, now) == ["mujoco 4.0.1 -> 4.2.0"]
    assert changed_versions({}, now) == []  # a run from before versions.json
    assert changed_versions(now, now) == []
    # Other gapref code on a resume is the ordinary case (a fix, then --resume).
    assert changed_versions({"gapref_commit": "a" * 40}, {"gapref_commit": "b" * 40}) == []


def test_an_unreadable_versions_file_reads_as_none(tmp_path: Path) -> None:
    run = RunDir(tmp_path)
    assert run.read_versions() == {}
    run.versions.write_text("[1, 2", encoding="utf-8")  # torn
    assert run.read_versions() == {}
    run.write_versions({"mujoco": "4.0.1"})
    assert run.read_versions() == {"mujoco": "4.0.1"}
