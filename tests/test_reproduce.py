"""The Table 1 grid: aggregation of hand-made runs, cell states, overrides, one tiny real grid."""

from __future__ import annotations

import concurrent.futures
import io
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console

import gapref.experiments.reproduce as reproduce_module
from gapref.config import ConfigError, resume_config, run_dir, to_json, train_config
from gapref.experiments.aggregate import (
    PAPER_HEADING,
    aggregate,
    cell_summary,
    table_lines,
    write_outputs,
)
from gapref.experiments.backends import _init_worker, _report, cell_state
from gapref.experiments.plots import on_common_grid
from gapref.experiments.reproduce import (
    ReproduceConfig,
    cell_name,
    cells,
    parse_extra,
    reproduce,
)
from gapref.rundir import RunDir
from procs import wait_for

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ENV = "Hopper-v5"

# Eval returns per (method, seed) at steps 1000, 2000, ...; the final-return window is 3.
EVALS = {
    ("real-reward", 0): [10.0, 20.0, 30.0, 40.0, 50.0],  # final (30+40+50)/3 = 40
    ("real-reward", 1): [0.0, 10.0, 20.0, 60.0, 70.0],  # final (20+60+70)/3 = 50
    ("gan-50", 0): [1.0, 2.0, 3.0, 4.0],  # final 3, steps to 4000 only
    ("gan-50", 1): [5.0, 6.0, 7.0, 8.0, 9.0],  # final 8, not done
}
# gan-50's simulated-human labels and billed seconds (cumulative, the last row counts).
GAN_FEEDBACK = {0: (50, 250.0, 120), 1: (70, 350.0, 300)}


def write_run(grid: Path, method: str, seed: int) -> Path:
    """A run directory as the trainer leaves it, with known eval and feedback rows."""
    run = grid / ENV / method / f"s{seed}"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"env": ENV, "method": method, "seed": seed}))
    rows: list[dict[str, Any]] = []
    values = EVALS[(method, seed)]
    for i, value in enumerate(values, start=1):
        rows.append({"step": i * 1000, "time": i, "sac/alpha": 0.1})
        rows.append(
            {"step": i * 1000, "time": i, "eval/return_mean": value, "eval/return_std": 1,
             "eval/length_mean": 100 + i}
        )  # fmt: skip
        if method == "gan-50":
            human, seconds, disc = GAN_FEEDBACK[seed]
            rows.append(
                {
                    "step": i * 1000,
                    "time": i,
                    "feedback/round": i,
                    "feedback/labels_simulated_human": human * i // len(values),
                    "feedback/labels_discriminator": disc * i // len(values),
                    "feedback/human_seconds": seconds * i / len(values),
                    "gan/oracle_accuracy": 0.5 + 0.1 * i,
                    "gan/human_asked": 5 if i in (1, 3) else 0,
                }
            )
    if (method, seed) != ("gan-50", 1):
        rows.append({"step": len(values) * 1000, "time": 9, "done": True, "wall_seconds": 9.0})
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return run


@pytest.fixture
def grid(tmp_path: Path) -> Path:
    root = tmp_path / "grid"
    for method, seed in EVALS:
        write_run(root, method, seed)
    return root


def test_cell_summary_reads_the_final_return_window(grid: Path) -> None:
    s = cell_summary(grid / ENV / "gan-50" / "s1")
    assert s["final_return"] == pytest.approx(8.0)
    assert s["final_length"] == pytest.approx(104.0)  # the same last 3 evaluations' lengths
    assert s["best_return"] == 9.0
    assert s["evaluations"] == 5
    assert s["steps_reached"] == 5000
    assert s["human_labels"] == 70
    assert s["discriminator_labels"] == 300
    assert s["human_hours"] == pytest.approx(350.0 / 3600)
    assert s["done"] is False
    assert cell_summary(grid / ENV / "real-reward" / "s0", window=1)["final_return"] == 50.0
    assert cell_summary(grid / ENV / "real-reward" / "s0")["done"] is True


def test_a_resumed_cell_counts_the_wall_time_of_each_process(grid: Path) -> None:
    """A cell stopped and resumed: its clock restarts at 0, and the grid adds the two."""
    run = grid / ENV / "real-reward" / "s0"
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    rows = [row for row in rows if not row.get("done")]  # the first process ends at 5 s
    rows.append({"step": 5000, "time": 2.0, "sac/alpha": 0.1})  # the second's clock
    rows.append({"step": 5000, "time": 7195.0, "done": True, "wall_seconds": 7196.0})
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert cell_summary(run)["wall_hours"] == pytest.approx(2.0)
    summary = aggregate(grid)
    # real-reward's other seed ran 9 s in one process: the mean per run is ~1 h.
    assert summary["per_method"]["real-reward"]["wall_hours_mean"] == pytest.approx(
        (7200.0 + 9.0) / 2 / 3600
    )
    assert "| real-reward | 45.0 ± 5.0 (2 seeds) | 0 | 0.00 | 1.00 |" in "\n".join(
        table_lines(summary)
    )


def test_aggregate_means_and_population_std(grid: Path) -> None:
    summary = aggregate(grid)
    assert summary["envs"] == [ENV]
    assert summary["methods"] == ["real-reward", "gan-50"]  # METHODS order
    real = summary["cells"][ENV]["real-reward"]
    assert real["final_returns"] == pytest.approx([40.0, 50.0])
    assert real["final_return_mean"] == pytest.approx(45.0)
    assert real["final_return_std"] == pytest.approx(5.0)  # population std: ddof 0
    assert real["seeds"] == [0, 1] and real["unfinished"] == []
    gan = summary["cells"][ENV]["gan-50"]
    assert gan["final_return_mean"] == pytest.approx(5.5)
    assert gan["final_return_std"] == pytest.approx(2.5)
    assert gan["unfinished"] == [1]
    assert gan["human_labels_mean"] == pytest.approx(60.0)
    assert gan["human_hours_mean"] == pytest.approx(300.0 / 3600)
    assert summary["per_method"]["real-reward"]["human_labels_mean"] == 0


def test_write_outputs_table_json_and_plots(grid: Path) -> None:
    paths = write_outputs(grid)
    names = {p.name for p in paths}
    assert names == {"table.md", "summary.json", f"curves_{ENV}.png", f"gan_test_{ENV}.png"}
    for path in paths:
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 1000

    table = (grid / "table.md").read_text()
    ours, paper = table.split(PAPER_HEADING)
    assert f"| method | {ENV} | human labels | human hours | wall hours a run |" in ours
    assert "| real-reward | 45.0 ± 5.0 (2 seeds) | 0 | 0.00 | 0.00 |" in ours
    assert "| gan-50 | 5.5 ± 2.5 (2 seeds, 1 unfinished) | 60 | 0.08 | 0.00 |" in ours
    assert "last 3 evaluations" in ours
    assert "| Real Reward (real-reward) | 88 | 3322 | 1882 | 8 |" in paper
    assert "| GAN-assisted-175 (gan-175) | 131 | 4124 | 8238 | 878 |" in paper
    assert "| Human-175 (human-175) | 107 | 1462 | 1158 | -128 |" in paper
    assert "Christiano et al. (2017)" in paper and "| 100 | 3900 | 5600 | -100 |" in paper

    numbers = json.loads((grid / "summary.json").read_text())
    cell = numbers["cells"][ENV]["real-reward"]
    assert cell["final_return_mean"] == pytest.approx(45.0)
    assert cell["final_return_std"] == pytest.approx(5.0)
    assert numbers["per_method"]["gan-50"]["human_hours_mean"] == pytest.approx(300.0 / 3600)
    assert numbers["paper_table1"]["synthetic-175"]["HalfCheetah-v5"] == 5514
    assert numbers["paper_table1"]["christiano (paper's citation)"]["Ant-v5"] == -100


def test_curves_meet_on_the_steps_every_seed_reached() -> None:
    steps, values = on_common_grid(
        [(np.array([0, 10, 20]), np.array([0.0, 10.0, 20.0])), (np.array([5, 15, 25]),
         np.array([1.0, 3.0, 5.0]))]
    )  # fmt: skip
    assert steps.tolist() == [5, 10, 15, 20]
    np.testing.assert_allclose(values, [[5, 10, 15, 20], [1, 2, 3, 4]])


def test_plot_needs_a_grid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from gapref.cli import main

    assert main(["plot", str(tmp_path)]) == 2
    assert "holds no runs" in capsys.readouterr().err


def test_status_says_where_each_cell_stands_and_writes_nothing(
    grid: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gapref.cli import main

    before = sorted((p, p.stat().st_mtime_ns) for p in grid.rglob("*"))
    argv = ["reproduce", "--envs", ENV, "--methods", "real-reward,gan-50", "--seeds", "3"]
    assert main([*argv, "--steps", "20000", "--out", str(grid), "--status"]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[1]: line for line in out.splitlines() if ENV in line}
    # real-reward s0 and s1 and gan-50 s0 are done; gan-50 s1 stopped at 5000 steps with
    # its last three evaluations at 7, 8 and 9; nobody started the two s2 cells.
    assert "done" in lines[f"{ENV}/real-reward/s0"] and "40.0" in lines[f"{ENV}/real-reward/s0"]
    assert lines[f"{ENV}/gan-50/s1"].split()[2:6] == ["│", "started", "│", "5,000"]
    assert "8.0" in lines[f"{ENV}/gan-50/s1"]
    assert "not started" in lines[f"{ENV}/gan-50/s2"]
    assert "3 done, 1 started, 2 not started" in out
    assert sorted((p, p.stat().st_mtime_ns) for p in grid.rglob("*")) == before
    assert not (grid / "table.md").exists()


def test_cell_state(grid: Path, tmp_path: Path) -> None:
    def state(run: Path) -> str:
        return cell_state(train_config(out=run))

    assert state(grid / ENV / "real-reward" / "s0") == "done"
    assert state(grid / ENV / "gan-50" / "s1") == "partial"
    assert state(tmp_path / "nothing-here") == "new"
    torn = grid / ENV / "real-reward" / "s1" / "metrics.jsonl"
    torn.write_text(torn.read_text().rsplit("\n", 2)[0] + '\n{"step": 6000, "ti')
    assert state(torn.parent) == "partial"


def one_sentence(err: pytest.ExceptionInfo[ConfigError]) -> str:
    message = str(err.value)
    assert message.endswith(".") and ". " not in message.rstrip(".").replace("e.g. ", "")
    return message


def test_cells_reject_a_bad_extra_override(tmp_path: Path) -> None:
    base = ReproduceConfig(envs="InvertedPendulum-v5", methods="real-reward", out=tmp_path)
    with pytest.raises(ConfigError) as err:
        cells(replace(base, extra=("eval_evry=5000",)))
    assert "'eval_evry' is not a setting of gapref train" in one_sentence(err)
    with pytest.raises(ConfigError) as err:
        cells(replace(base, extra=("eval_every=often",)))
    assert "eval_every takes a value of type int" in one_sentence(err)
    with pytest.raises(ConfigError) as err:
        cells(replace(base, extra=("seed=4",)))
    assert "--seeds" in one_sentence(err)
    with pytest.raises(ConfigError, match="'Nope-v5' is not a Gymnasium MuJoCo env"):
        cells(replace(base, envs="Nope-v5"))
    assert parse_extra(["actor-hidden=32,32", "teacher_beta=inf", "progress=false"]) == {
        "actor_hidden": (32, 32),
        "teacher_beta": float("inf"),
        "progress": False,
    }
    grid = cells(replace(base, seeds=2, extra=("eval_every=500",)))
    assert [run_dir(c) for c in grid] == [
        tmp_path / "InvertedPendulum-v5/real-reward/s0",
        tmp_path / "InvertedPendulum-v5/real-reward/s1",
    ]
    assert all(c.eval_every == 500 and not c.progress and c.threads == 1 for c in grid)


def test_a_saved_cell_is_compared_on_what_the_grid_sets_not_on_changed_defaults(
    tmp_path: Path,
) -> None:
    base = ReproduceConfig(
        envs="InvertedPendulum-v5",
        methods="real-reward",
        seeds=1,
        out=tmp_path,
        extra=("eval_every=500",),
    )
    (cell,) = cells(base)
    saved = json.loads(json.dumps(to_json(cell)))
    saved["audits_per_round"] = 2  # a default of an older gapref, not set by the grid
    run_dir(cell).mkdir(parents=True)
    (run_dir(cell) / "config.json").write_text(json.dumps(saved))
    assert cells(base)  # resumed later with its saved config: no reason to refuse it
    with pytest.raises(ConfigError) as err:
        cells(replace(base, extra=("eval_every=600",)))
    assert "holds a run with eval_every=500, not 600" in one_sentence(err)
    with pytest.raises(ConfigError) as err:
        cells(replace(base, steps=base.steps + 1))
    assert "holds a run with steps=" in one_sentence(err)


def test_ray_backend_without_ray_says_how_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    cfg = ReproduceConfig(
        envs="InvertedPendulum-v5", methods="real-reward", seeds=1, out=tmp_path, backend="ray"
    )
    with pytest.raises(
        ConfigError, match=r"the Ray backend needs Ray: pip install 'gapref\[ray\]'"
    ):
        reproduce(cfg, console=Console(file=io.StringIO()))


TINY = (
    "steps=300",
    "num_envs=1",
    "learning_starts=100",
    "labels_initial=5",
    "labels_per_round=5",
    "feedback_every=100",
    "segment_length=5",
    "eval_every=300",
    "eval_episodes=1",
    "log_every=100",
    "checkpoint_every=300",
    "nets=tiny",
)


def test_tiny_grid_trains_then_skips_on_restart(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = ReproduceConfig(
        envs="InvertedPendulum-v5",
        methods="real-reward,synthetic-175",
        seeds=1,
        out=tmp_path / "grid",
        workers=2,
        extra=TINY,
    )
    log = io.StringIO()
    paths = reproduce(cfg, console=Console(file=log, width=200))
    assert log.getvalue().count(": trained") == 2, log.getvalue()
    table = (cfg.out / "table.md").read_text()
    assert "| real-reward | " in table and "| synthetic-175 | " in table
    assert {p.name for p in paths} >= {"table.md", "summary.json", "curves_InvertedPendulum-v5.png"}
    metrics = {run_dir(c): (run_dir(c) / "metrics.jsonl").read_bytes() for c in cells(cfg)}
    assert all(cell_state(c) == "done" for c in cells(cfg))
    # Each cell has its report, as a gapref train run does.
    for c in cells(cfg):
        report = (run_dir(c) / "report.md").read_text()
        assert report.startswith(f"# InvertedPendulum-v5 — {c.method} (seed 0)")

    log = io.StringIO()
    reproduce(cfg, console=Console(file=log, width=200))
    assert log.getvalue().count(": skipped (done)") == 2, log.getvalue()
    assert ": trained" not in log.getvalue()
    assert {run_dir(c): (run_dir(c) / "metrics.jsonl").read_bytes() for c in cells(cfg)} == metrics

    # A finished cell of other gapref code is still skipped, and the restart names both commits.
    first, second = cells(cfg)
    RunDir(run_dir(first)).write_versions({"gapref_commit": "0123456789abcdef"})
    RunDir(run_dir(second)).write_versions({"gapref_commit": "fedcba9876543210"})
    monkeypatch.setattr(reproduce_module, "source_commit", lambda: "fedcba9876543210")
    # Their table is refused, in one sentence naming both commits' cells ...
    with pytest.raises(ConfigError, match="0123456789abcdef .InvertedPendulum-v5/real-rew"):
        reproduce(cfg, console=Console(file=io.StringIO(), width=200))
    # ... unless the grid allows it.
    log = io.StringIO()
    reproduce(replace(cfg, allow_mixed_versions=True), console=Console(file=log, width=200))
    assert "different commits or library versions" in (cfg.out / "table.md").read_text()
    assert (
        f"{cell_name(first)}: skipped (done, on gapref 0123456, not this fedcba9;" in log.getvalue()
    )
    assert f"{cell_name(second)}: skipped (done)\n" in log.getvalue(), log.getvalue()


def test_a_cell_whose_report_fails_says_so_and_is_still_done(tmp_path: Path) -> None:
    """The report comes after training: a damaged file costs the cell its report, with a
    note naming what to run, never the cell itself."""
    cell = tmp_path / "cell"
    cell.mkdir()
    (cell / "config.json").write_text('{"env": "Hopper-v5", "method": "human-100"}')
    (cell / "metrics.jsonl").write_text('{"step": 1, "time": 0.1}\n{"time": 0.2}\n')
    log = io.StringIO()
    _report(RunDir(cell), "Hopper-v5", Console(file=log, width=300))
    assert "note: no report for this cell" in log.getvalue()
    assert f"gapref plot {cell} retries" in log.getvalue()
    assert not (cell / "report.md").exists()


def test_a_killed_grid_stops_its_workers_and_a_restart_resumes_the_cell(tmp_path: Path) -> None:
    """kill -9 of the grid: its worker checkpoints and exits instead of training on unseen."""
    args = ["--envs", "InvertedPendulum-v5", "--methods", "real-reward", "--seeds", "1"]
    args += ["--steps", "3000", "--workers", "1", "--out", str(tmp_path / "grid")]
    extra = ("num_envs=1", "learning_starts=100", "log_every=100", "eval_every=3000")
    extra += ("eval_episodes=1", "checkpoint_every=100000", "nets=tiny")
    grid = subprocess.Popen(
        [sys.executable, "-m", "gapref.cli", "reproduce", *args, "--extra", *extra],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    cell = tmp_path / "grid" / "InvertedPendulum-v5" / "real-reward" / "s0"
    metrics = cell / "metrics.jsonl"
    wait_for(lambda: metrics.exists() and '"sac/critic_loss"' in metrics.read_text(), grid)
    workers = subprocess.run(
        ["pgrep", "-P", str(grid.pid)], capture_output=True, text=True, check=False
    ).stdout.split()
    assert grid.poll() is None and workers, "the cell finished before it could be killed"
    os.kill(grid.pid, signal.SIGKILL)
    grid.wait()

    def alive(pid: str) -> bool:
        try:
            return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
        except FileNotFoundError:
            return False

    # The worker's Ctrl-C lands between two of its Python steps: after a compilation, which on
    # a loaded machine takes tens of seconds. A worker that trained on would finish its cell,
    # which the "partial" below refuses.
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and any(alive(pid) for pid in workers):
        time.sleep(0.1)
    assert not any(alive(pid) for pid in workers), "the workers outlived their grid"
    assert (cell / "checkpoints" / "latest.ckpt").exists()
    assert cell_state(resume_config(cell)) == "partial"

    cfg = ReproduceConfig(
        envs="InvertedPendulum-v5",
        methods="real-reward",
        seeds=1,
        steps=3000,
        workers=1,
        out=tmp_path / "grid",
        extra=extra,
    )
    log = io.StringIO()
    reproduce(cfg, console=Console(file=log, width=200))
    assert "real-reward/s0: resumed and finished" in log.getvalue(), log.getvalue()
    assert cell_state(cells(cfg)[0]) == "done"


def test_a_run_directory_in_use_is_refused_with_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gapref.cli import main
    from gapref.train import exclusive

    cfg = ReproduceConfig(
        envs="InvertedPendulum-v5", methods="real-reward", seeds=1, out=tmp_path, extra=TINY
    )
    reproduce(cfg, console=Console(file=io.StringIO()))
    run = run_dir(cells(cfg)[0])
    with exclusive(run):
        busy = r"is in use by another gapref process \(pid \d+\)"
        with pytest.raises(ConfigError, match=busy), exclusive(run):
            pass
        capsys.readouterr()
        assert main(["train", "--resume", str(run)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("gapref: error: ") and "is in use by another gapref process" in err
        assert err.count("\n") == 0, err
    with exclusive(run):  # released with its holder
        pass


@pytest.mark.slow  # starts Ray: minutes on two cores; make test-slow installs Ray
def test_ray_local_mode_gives_the_same_table_as_the_local_backend(tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    import os

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    common = {
        "envs": "InvertedPendulum-v5",
        "methods": "real-reward,synthetic-175",
        "seeds": 1,
        "extra": TINY,
    }
    local = ReproduceConfig(**common, out=tmp_path / "local", workers=2)  # type: ignore[arg-type]
    reproduce(local, console=Console(file=io.StringIO()))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray = ReproduceConfig(**common, out=tmp_path / "ray", backend="ray")  # type: ignore[arg-type]
        reproduce(on_ray, console=Console(file=io.StringIO()))
    finally:
        ray.shutdown()

    def returns(grid: Path) -> dict[str, object]:
        cells_ = json.loads((grid / "summary.json").read_text())["cells"]["InvertedPendulum-v5"]
        return {m: c["final_returns"] for m, c in cells_.items()}

    assert returns(tmp_path / "ray") == returns(tmp_path / "local")
    table = (tmp_path / "ray" / "table.md").read_text()
    assert "| real-reward | " in table and "| synthetic-175 | " in table


def _affinity(_: int) -> tuple[int, ...]:
    time.sleep(0.5)  # keep this worker busy, so that the other worker takes the next task
    return tuple(sorted(os.sched_getaffinity(0)))


def test_local_workers_get_a_core_each() -> None:
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=2,
        mp_context=context,
        initializer=_init_worker,
        initargs=(os.getpid(), context.Value("i", 0), 2),
    ) as pool:
        seen = set(pool.map(_affinity, range(4)))
    assert seen == {(cores[0],), (cores[1],)}
