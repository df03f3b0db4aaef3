"""Runs survive kill -9 at any moment: resume completes the budget and loses no label."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from gapref import checkpoint
from gapref.cli import main
from gapref.rundir import RunDir
from procs import wait_for

STEPS = 2400
FLAGS = [
    "--env",
    "Hopper-v5",
    "--method",
    "synthetic-175",
    "--steps",
    str(STEPS),
    "--seed",
    "1",
    "--num-envs",
    "2",
    "--learning-starts",
    "400",
    "--labels-initial",
    "20",
    "--labels-per-round",
    "10",
    "--feedback-every",
    "400",
    "--eval-every",
    "1200",
    "--eval-episodes",
    "1",
    "--log-every",
    "200",
    "--segment-length",
    "20",
    "--checkpoint-every",
    "400",
    # The default learner on tiny networks: what these tests check does not need 256 units.
    "--nets",
    "tiny",
    "--no-progress",
]


def labels(run: Path) -> dict[int, tuple[int, float | None, str]]:
    """Label id -> (query id, p, source), read straight from the SQLite file."""
    with sqlite3.connect(run / "prefs.sqlite") as conn:
        rows = conn.execute("SELECT id, query_id, p, source FROM labels").fetchall()
    return {r[0]: (r[1], r[2], r[3]) for r in rows}


def start(run: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "gapref.cli", "train", *FLAGS, "--out", str(run)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )


def label_count(run: Path) -> int:
    try:
        return len(labels(run))
    except sqlite3.Error:
        return 0


def in_sac_updates(run: Path) -> bool:
    path = run / "metrics.jsonl"
    return path.exists() and '"sac/critic_loss"' in path.read_text()


KILL_POINTS: dict[str, Callable[[Path], bool]] = {
    "during SAC updates": in_sac_updates,
    "right after labels were stored": lambda run: label_count(run) >= 30,
    "during a checkpoint write": lambda run: (run / "checkpoints" / ".latest.ckpt.tmp").exists(),
}


#: The fast suite kills at the moment labels are at stake; the slow tests at the other two.
FAST_MOMENT = "right after labels were stored"


@pytest.mark.parametrize(
    "moment",
    [m if m == FAST_MOMENT else pytest.param(m, marks=pytest.mark.slow) for m in KILL_POINTS],
)
def test_kill_9_then_resume_keeps_every_label(
    tmp_path: Path, moment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    proc = start(run)
    hit = wait_for(lambda: KILL_POINTS[moment](run), proc)
    if not hit and moment == "during a checkpoint write":
        pytest.skip("the checkpoint write was too quick to catch")
    assert hit, proc.stderr.read().decode() if proc.stderr else ""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = labels(run)
    # The run recorded what it started on; resumed under another MuJoCo, it says so.
    started_on = RunDir(run).read_versions()
    assert started_on["mujoco"] == metadata.version("mujoco")
    RunDir(run).write_versions(started_on | {"mujoco": "3.0.0"})

    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    said = " ".join(capsys.readouterr().err.split())  # rich wraps long lines
    assert f"mujoco 3.0.0 -> {started_on['mujoco']}" in said

    after = labels(run)
    assert all(after[i] == before[i] for i in before), "a stored label changed or vanished"
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["done"] is True and rows[-1]["step"] >= STEPS
    with sqlite3.connect(run / "prefs.sqlite") as conn:
        # No query was answered twice and none is left pending ...
        assert (
            conn.execute(
                "SELECT COUNT(*) FROM "
                "(SELECT query_id FROM labels GROUP BY query_id HAVING COUNT(*) > 1)"
            ).fetchone()[0]
            == 0
        )
        assert (
            conn.execute("SELECT COUNT(*) FROM queries WHERE status = 'pending'").fetchone()[0] == 0
        )
        # ... and no round was asked again: 20 first, then 10 a round.
        per_round = dict(conn.execute("SELECT round, COUNT(*) FROM queries GROUP BY round"))
    assert per_round[0] == 20 and all(c == 10 for r, c in per_round.items() if r > 0)
    assert sorted(per_round) == list(range(len(per_round)))


def test_a_torn_checkpoint_falls_back_to_the_previous(tmp_path: Path) -> None:
    checkpoint.save({"step": 1, "x": np.zeros(3)}, tmp_path)
    checkpoint.save({"step": 2, "x": np.ones(3)}, tmp_path)
    latest = tmp_path / checkpoint.LATEST
    latest.write_bytes(latest.read_bytes()[:40])  # torn by a crash
    with pytest.warns(RuntimeWarning, match="unreadable"):
        state, path = checkpoint.load(tmp_path)
    assert state["step"] == 1 and path.name == checkpoint.PREVIOUS


def test_no_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint was written yet"):
        checkpoint.load(tmp_path)


def test_torn_metrics_line_is_dropped_and_later_rows_cut(tmp_path: Path) -> None:
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"step": 10}\n{"step": 20}\n{"step": 30}\n{"step": 4')
    with pytest.warns(RuntimeWarning, match="torn"):
        kept = RunDir(tmp_path).truncate_metrics(20)
    assert kept == 2
    assert [json.loads(x)["step"] for x in path.read_text().splitlines()] == [10, 20]


def test_resume_of_a_directory_without_a_run_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "config.json does not exist" in err and "Traceback" not in err


def test_nan_in_the_reward_model_stops_the_run_with_a_diagnostic(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from gapref.preference.reward_model import RewardModel

    real = RewardModel.reward

    def poisoned(
        self: RewardModel, obs: np.ndarray, act: np.ndarray, bonus: float = 0.0
    ) -> np.ndarray:
        reward = real(self, obs, act, bonus)
        return reward * float("nan") if self.fitted else reward

    monkeypatch.setattr(RewardModel, "reward", poisoned)
    run = tmp_path / "nan"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["train", *FLAGS, "--out", str(run)])
    err = capsys.readouterr().err
    assert code == 3
    assert "numerical fault" in err and "reward model's output is not finite" in err
    assert "round 1" in err and "Traceback" not in err
    assert label_count(run) == 20  # the labels of the failed round are kept


#: gan-50 through `gapref train`, shrunk: the person's 20 labels train the discriminator,
#: trusted from its first fit and sure of every pair here (so that it answers in the first
#: rounds of a 2400-step run), which then answers 30 a round, audited by the person, within a
#: person budget of 40.
_GAN_OVERRIDES = {"--method": "gan-50", "--labels-per-round": "30"}
GAN_FLAGS = [
    *(_GAN_OVERRIDES.get(before, flag) for before, flag in zip(["", *FLAGS], FLAGS, strict=False)),
    *("--human-budget", "40", "--trust-accuracy", "0.0", "--gan-confidence", "0.5"),
]


@pytest.mark.slow
def test_gan_50_through_train_stores_the_discriminators_answers_and_resumes_mid_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "gan"
    proc = subprocess.Popen(
        [sys.executable, "-m", "gapref.cli", "train", *GAN_FLAGS, "--out", str(run)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )

    def machine_answered() -> bool:
        try:
            return any(source == "discriminator" for _, _, source in labels(run).values())
        except sqlite3.Error:
            return False

    assert wait_for(machine_answered, proc), proc.stderr.read().decode() if proc.stderr else ""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = labels(run)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    after = labels(run)
    assert all(after[i] == before[i] for i in before), "a stored label changed or vanished"
    sources = [source for _, _, source in after.values()]
    person = sources.count("simulated_human")
    assert sources.count("discriminator") >= 30 and 20 <= person <= 40  # the budget held
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["done"] is True
    assert any("gan/oracle_accuracy" in r for r in rows)  # the GAN-test was measured
    report = (run / "report.md").read_text()
    assert "GAN-assisted labeling" in report
