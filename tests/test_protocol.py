"""The protocol of every learning table: one commit, the same seeds, IQM and intervals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gapref.errors import ConfigError
from gapref.experiments.aggregate import write_outputs
from gapref.experiments.protocol import (
    bootstrap_interval,
    iqm,
    iqm_with_interval,
    probability_of_improvement,
)
from gapref.versions import installed_versions

ENVS = ("Hopper-v5", "Walker2d-v5")


def write_cell(
    grid: Path,
    env: str,
    method: str,
    seed: int,
    final: float,
    versions: dict[str, str] | None = None,
    steps: int = 3000,
) -> Path:
    """A finished run whose last three evaluations average to ``final``."""
    run = grid / env / method / f"s{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": env, "method": method, "seed": seed}))
    rows = [
        {"step": step, "time": i + 1, "eval/return_mean": final, "eval/length_mean": 1000}
        for i, step in enumerate(range(1000, steps + 1, 1000))
    ]
    rows.append({"step": steps, "time": 9, "done": True})
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    record = installed_versions() | {"gapref_commit": "a" * 40} if versions is None else versions
    (run / "versions.json").write_text(json.dumps(record))
    return run


def protocol_grid(tmp_path: Path) -> Path:
    """real-reward on seeds 0-4; human-100 at about half of it; oracle-100 at about 0.8;
    a row on seeds 0-2 only; one that ran fewer steps."""
    grid = tmp_path / "grid"
    for e, env in enumerate(ENVS):
        for seed in range(5):
            write_cell(grid, env, "real-reward", seed, 1000.0 * (e + 1) + 10 * seed)
            write_cell(grid, env, "human-100", seed, 500.0 * (e + 1) + 40 * seed)
            write_cell(grid, env, "oracle-100", seed, 800.0 * (e + 1) + 30 * seed)
            write_cell(grid, env, "surf", seed, 700.0 * (e + 1), steps=2000)
        for seed in range(3):
            write_cell(grid, env, "human-250", seed, 900.0 * (e + 1))
    return grid


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    # Eight values: the middle four are 3, 4, 5, 6 whatever the tails hold.
    assert iqm(np.array([-100.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 1000.0])) == pytest.approx(4.5)
    assert iqm(np.ones((3, 4))) == pytest.approx(1.0)


def test_probability_of_improvement_counts_ties_a_half_and_averages_tasks() -> None:
    x = [np.array([2.0, 3.0]), np.array([1.0])]
    y = [np.array([1.0, 3.0]), np.array([1.0])]
    # task 0: pairs (2>1) (2<3) (3>1) (3=3) -> (1 + 0 + 1 + 0.5) / 4 = 0.625; task 1: tie 0.5
    assert probability_of_improvement(x, y) == pytest.approx((0.625 + 0.5) / 2)
    with pytest.raises(ValueError, match="same tasks"):
        probability_of_improvement(x, y[:1])


def test_the_stratified_bootstrap_keeps_each_task_and_narrows_with_more_seeds() -> None:
    rng = np.random.default_rng(3)
    few = [rng.normal(1.0, 0.3, 5), rng.normal(0.5, 0.3, 5)]
    many = [rng.normal(1.0, 0.3, 200), rng.normal(0.5, 0.3, 200)]
    low_few, high_few = iqm_with_interval(few)["interval"]
    low_many, high_many = iqm_with_interval(many)["interval"]
    assert low_few < iqm(np.concatenate(few)) < high_few
    assert high_many - low_many < (high_few - low_few) / 3
    # Stratified: a task never borrows another's runs, so a resample of two constant tasks
    # keeps their pooled mean exactly.
    constant = [np.full(4, 1.0), np.full(4, 3.0)]
    assert bootstrap_interval(lambda t: float(np.concatenate(t).mean()), constant) == (2.0, 2.0)


def test_the_same_grid_gives_the_same_intervals(tmp_path: Path) -> None:
    grid = protocol_grid(tmp_path)
    write_outputs(grid)
    first = json.loads((grid / "summary.json").read_text())["protocol"]
    write_outputs(grid)
    assert json.loads((grid / "summary.json").read_text())["protocol"] == first


def test_the_protocol_uses_the_reference_seeds_and_leaves_other_rows_out(tmp_path: Path) -> None:
    grid = protocol_grid(tmp_path)
    write_outputs(grid)
    result = json.loads((grid / "summary.json").read_text())["protocol"]
    assert result["seeds"] == [0, 1, 2, 3, 4]
    assert result["versions"]["commit"] == "a" * 40
    assert result["reference"] == "real-reward" and result["default"] == "human-100"
    assert set(result["rows"]) == {"real-reward", "human-100", "oracle-100"}
    assert "seeds 3, 4 not finished" in result["left_out"]["human-250"]
    assert "steps" in result["left_out"]["surf"]
    oracle, human = result["rows"]["oracle-100"], result["rows"]["human-100"]
    # Shares against real-reward on the same five seeds: 820 / 1020 on Hopper.
    hopper = oracle["per_env"]["Hopper-v5"]
    assert hopper["share"] == pytest.approx(np.mean([800 + 30 * s for s in range(5)]) / 1020)
    assert hopper["std"] == pytest.approx(np.std([800 + 30 * s for s in range(5)]))
    assert human["iqm"] < oracle["iqm"] < result["rows"]["real-reward"]["iqm"]
    low, high = oracle["interval"]
    assert low <= oracle["iqm"] <= high
    # oracle-100 scores above human-100 on every seed of both envs.
    assert oracle["improvement"] == pytest.approx(1.0)
    assert human["improvement"] is None
    table = (grid / "table.md").read_text()
    assert "## The protocol" in table
    assert "Seeds 0, 1, 2, 3, 4 on every row" in table
    assert f"gapref {'a' * 40}" in table
    assert "human-250 (seeds 3, 4 not finished on Hopper-v5)" in table


def test_cells_of_two_commits_are_refused_in_one_sentence_naming_them(tmp_path: Path) -> None:
    grid = protocol_grid(tmp_path)
    odd = installed_versions() | {"gapref_commit": "b" * 40}
    cell = grid / "Hopper-v5" / "human-100" / "s3"
    (cell / "versions.json").write_text(json.dumps(odd))
    with pytest.raises(ConfigError) as err:
        write_outputs(grid)
    message = str(err.value)
    assert message.count(". ") <= 1 + message.count("e.g. ")
    assert "Hopper-v5/human-100/s3" in message and "b" * 12 in message
    assert "--allow-mixed-versions" in message
    assert not (grid / "table.md").exists()
    write_outputs(grid, allow_mixed_versions=True)
    result = json.loads((grid / "summary.json").read_text())["protocol"]
    assert result["versions"]["mixed"] is True
    assert "different commits or library versions" in (grid / "table.md").read_text()


def test_a_library_version_counts_as_a_difference(tmp_path: Path) -> None:
    grid = protocol_grid(tmp_path)
    odd = installed_versions() | {"gapref_commit": "a" * 40, "mujoco": "0.0.1"}
    (grid / "Walker2d-v5" / "real-reward" / "s0" / "versions.json").write_text(json.dumps(odd))
    with pytest.raises(ConfigError, match="mujoco 0.0.1"):
        write_outputs(grid)


def test_plot_command_refuses_mixed_cells_with_exit_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gapref.cli import main

    grid = protocol_grid(tmp_path)
    (grid / "Hopper-v5" / "surf" / "s0" / "versions.json").unlink()
    assert main(["plot", str(grid)]) == 2
    err = capsys.readouterr().err
    assert "versions not recorded (Hopper-v5/surf/s0)" in err
    assert main(["plot", str(grid), "--allow-mixed-versions"]) == 0
