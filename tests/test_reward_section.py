"""The grid table's section on the reward model where the policy goes."""

from __future__ import annotations

import json
from pathlib import Path

from gapref.experiments.aggregate import write_outputs
from gapref.versions import installed_versions


def _cell(grid: Path, env: str, method: str, seed: int, on_policy: float | None) -> None:
    """A finished cell; with ``on_policy``, a reward model that orders 0.9 of fresh pairs
    right and ``on_policy`` of the policy's own."""
    run = grid / env / method / f"s{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": env, "method": method, "seed": seed}))
    rows: list[dict[str, object]] = []
    for i, step in enumerate(range(1000, 6001, 1000)):
        row: dict[str, object] = {"step": step, "time": i, "eval/return_mean": 100.0}
        if on_policy is not None:
            row |= {"reward/policy_accuracy": on_policy, "reward/policy_rank_corr": 0.2}
            rows.append({"step": step, "time": i, "reward/oracle_accuracy": 0.9})
        rows.append(row)
    rows.append({"step": 6000, "time": 9, "done": True})
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    versions = installed_versions() | {"gapref_commit": "a" * 40}
    (run / "versions.json").write_text(json.dumps(versions))


def test_the_table_sets_the_policys_own_segments_beside_fresh_pairs(tmp_path: Path) -> None:
    grid = tmp_path / "grid"
    for seed in range(2):
        _cell(grid, "Hopper-v5", "real-reward", seed, None)
        _cell(grid, "Hopper-v5", "human-100", seed, 0.5 + 0.1 * seed)
    write_outputs(grid)
    table = (grid / "table.md").read_text()
    section = table.split("## The reward model where the policy goes")[1]
    assert "| human-100 | 0.90  /  0.55  /  0.20 |" in section
    assert "real-reward" not in section.split("##")[0]  # no reward model, no row
    summary = json.loads((grid / "summary.json").read_text())
    run = summary["cells"]["Hopper-v5"]["human-100"]["runs"]["s1"]
    assert run["policy_accuracy"] == 0.6 and run["reward_accuracy"] == 0.9


def test_a_grid_without_reward_models_has_no_such_section(tmp_path: Path) -> None:
    grid = tmp_path / "grid"
    _cell(grid, "Hopper-v5", "real-reward", 0, None)
    write_outputs(grid)
    assert "where the policy goes" not in (grid / "table.md").read_text()
