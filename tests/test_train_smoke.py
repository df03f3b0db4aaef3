"""A small `gapref train` on Hopper-v5 in which every phase really runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gapref.cli import main
from gapref.data.store import PreferenceStore
from gapref.rl.agent import SAC

# Its module fixtures are costly: every test of this file runs in one test process.
pytestmark = pytest.mark.xdist_group("smoke")

SMOKE = [
    "--env",
    "Hopper-v5",
    "--method",
    "christiano",
    "--steps",
    "1200",
    "--seed",
    "3",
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
    "600",
    "--eval-episodes",
    "1",
    "--log-every",
    "200",
    "--segment-length",
    "20",
    "--candidates-per-query",
    "4",
    "--nets",
    "tiny",
    "--no-progress",
]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["train", *SMOKE, "--out", str(out)]) == 0
    return out


def rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_every_phase_ran(smoke_run: Path) -> None:
    metrics = rows(smoke_run)
    sac = [r for r in metrics if "sac/critic_loss" in r]
    feedback = [r for r in metrics if "feedback/round" in r]
    evals = [r for r in metrics if "eval/return_mean" in r]
    assert sac, "no SAC gradient step was logged"
    # Rounds at 400, 800 and 1200 env steps: 20 + 10 + 10 labels, three reward fits.
    assert [r["feedback/labels_total"] for r in feedback] == [20, 30, 40]
    assert [r["reward/num_labels"] for r in feedback] == [20, 30, 40]
    assert all(0.0 <= r["reward/oracle_accuracy"] <= 1.0 for r in feedback)
    assert [r["step"] for r in evals] == [600, 1200]
    # Each evaluation after the first fit judges r̂ where the policy goes now.
    for r in evals:
        assert 0.0 <= r["reward/policy_accuracy"] <= 1.0
        assert -1.0 <= r["reward/policy_rank_corr"] <= 1.0
        assert isinstance(r["eval/learned_return_mean"], float)
    assert metrics[-1]["done"] is True


def test_the_last_row_says_how_far_the_recorded_episode_went(smoke_run: Path) -> None:
    """Hopper's task is to move forward: the done row holds the clip's distance, qpos[0] at
    its end minus at its start, over the episode's simulated seconds (0.008 s a step)."""
    states = np.load(smoke_run / "policy_states.npy")
    last = rows(smoke_run)[-1]
    assert last["eval/policy_episode_distance_m"] == pytest.approx(states[-1, 0] - states[0, 0])
    assert last["eval/policy_episode_seconds"] == pytest.approx(len(states) * 0.008)
    assert "| Recorded episode | moved " in (smoke_run / "report.md").read_text()


def test_labels_reached_the_store_with_their_source_and_time(smoke_run: Path) -> None:
    with PreferenceStore(smoke_run / "prefs.sqlite") as store:
        counts = store.label_counts()
        assert counts["simulated_human"] == 40
        assert store.human_seconds() == pytest.approx(40 * 5.0)
        assert len(store.labeled_pairs()) == 40  # none skipped: all are training data
        assert store.num_queries("pending") == 0


def test_outputs_and_report(smoke_run: Path) -> None:
    config = json.loads((smoke_run / "config.json").read_text())
    # Every setting is saved resolved, presets included: a resume keeps them.
    assert config["method"] == "christiano" and config["query_selection"] == "disagreement"
    assert config["learner"] == "crossq" and config["labels_per_round"] == 10
    assert (smoke_run / "checkpoints" / "final.ckpt").is_file()
    assert any((smoke_run / "tb").iterdir())
    report = (smoke_run / "report.md").read_text()
    assert "Hopper-v5" in report and "simulated_human | 40" in report
    png = (smoke_run / "learning_curve.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 5000


def test_eval_command_runs_the_saved_policy(
    smoke_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["eval", str(smoke_run), "--episodes", "2"]) == 0
    assert "true return" in capsys.readouterr().out


def test_real_reward_run_asks_no_labels(tmp_path: Path) -> None:
    out = tmp_path / "rr"
    flags = [
        "--env",
        "Hopper-v5",
        "--method",
        "real-reward",
        "--steps",
        "600",
        "--num-envs",
        "2",
        "--learning-starts",
        "200",
        "--eval-every",
        "600",
        "--eval-episodes",
        "1",
        "--nets",
        "tiny",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main(["train", *flags]) == 0
    with PreferenceStore(out / "prefs.sqlite") as store:
        assert sum(store.label_counts().values()) == 0
    assert not [r for r in rows(out) if "feedback/round" in r]


def test_eval_writes_a_video_of_the_policy(smoke_run: Path, tmp_path: Path) -> None:
    import imageio.v3 as iio

    video = tmp_path / "policy.mp4"
    assert main(["eval", str(smoke_run), "--episodes", "1", "--video", str(video)]) == 0
    frames = iio.imread(video)
    assert frames.ndim == 4 and frames.shape[0] >= 2 and frames.shape[-1] == 3


def pre_trained_run(out: Path, method: str, *flags: str) -> Path:
    """A smoke run of ``method`` with 400 steps of PEBBLE's pre-training after the warm-up."""
    run = [*SMOKE, "--method", method, "--steps", "1200", "--pretrain-steps", "400"]
    assert main(["train", *run, *flags, "--out", str(out)]) == 0
    return out


def count_critic_resets(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """One entry per reset of the run's critics, filled in as it trains."""
    resets: list[int] = []
    reset = SAC.reset_critics

    def counted(self: SAC) -> None:
        resets.append(1)
        reset(self)

    monkeypatch.setattr(SAC, "reset_critics", counted)
    return resets


def test_surf_pre_trains_then_asks_and_fits_with_pseudo_labels(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # surf is PEBBLE's pre-training plus SURF's reward fit: every piece of both runs here.
    resets = count_critic_resets(monkeypatch)
    out = pre_trained_run(tmp_path / "surf", "surf", "--learner", "crossq")
    assert resets == [1]  # the critics of the intrinsic reward go when pre-training ends
    metrics = rows(out)
    feedback = [r for r in metrics if "feedback/round" in r]
    # No label during the random warm-up (400) and the pre-training (400 more).
    assert [r["step"] for r in feedback] == [800, 1200]
    assert [r["reward/num_labels"] for r in feedback] == [20, 30]
    saved = json.loads((out / "config.json").read_text())
    assert saved["pretrain_steps"] == 400 and saved["pseudo_label_threshold"] == 0.99
    assert saved["temporal_crop"] == 0.9 and saved["query_selection"] == "disagreement"
    # Pre-training learned from the state entropy (normalised to unit spread, so its mean is
    # well above 0), not from the unfitted reward model's r̂, which is exactly 0.
    pre = [r["sac/reward_mean"] for r in metrics if "sac/reward_mean" in r and r["step"] <= 800]
    assert pre and min(pre) > 0.5, pre


def test_a_warm_start_fits_r_hat_to_the_pre_training_reward_and_keeps_the_critics(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    resets = count_critic_resets(monkeypatch)
    warm = ["--reward-denoise", "rime", "--reward-warm-start", "300", "--learner", "sac"]
    out = pre_trained_run(tmp_path / "warm", "pebble", *warm)
    assert resets == []
    metrics = rows(out)
    warm = [i for i, r in enumerate(metrics) if "reward/warm_start_loss" in r]
    first_fit = next(i for i, r in enumerate(metrics) if "feedback/round" in r)
    assert len(warm) == 1 and metrics[warm[0]]["step"] == 800  # when pre-training ends,
    assert warm[0] < first_fit  # before the first labels are fitted
    # The targets lie in [-1, 1] with most of their spread near 0; 300 steps fit them well.
    assert 0.0 < metrics[warm[0]]["reward/warm_start_loss"] < 0.05


def test_runes_bonus_is_logged_at_each_fit_and_decays_with_the_env_steps(
    smoke_run: Path, tmp_path: Path
) -> None:
    out = tmp_path / "rune"
    flags = [*SMOKE, "--exploration-bonus", "0.5", "--exploration-decay", "1e-3"]
    assert main(["train", *flags, "--out", str(out)]) == 0
    fits = [r for r in rows(out) if "reward/exploration_bonus" in r]
    assert [r["step"] for r in fits] == [400, 800, 1200]
    for r in fits:
        assert r["reward/exploration_bonus"] == pytest.approx(0.5 * (1 - 1e-3) ** r["step"])
    # Off (the default), nothing is logged: the rows of every other run stay as they were.
    assert not [r for r in rows(smoke_run) if "reward/exploration_bonus" in r]
    saved = json.loads((out / "config.json").read_text())
    assert saved["exploration_bonus"] == 0.5 and saved["exploration_decay"] == 1e-3


#: The smoke run's metrics rows as gapref wrote them before the component configs (495d250).
PINNED = Path(__file__).parent / "data" / "smoke_rows_495d250.json"
#: Keys that measure the machine, not the run.
_TIMING = ("rollout/steps_per_second", "time")
#: Keys added since the pin, each a report of what was already there: how many of the
#: simulated person's labels disagree with the true return (evaluation only); how r̂ judges
#: the newest policy's own segments and evaluated episodes (evaluation only, drawn with their
#: own generator: the run's counts and rounds stay as pinned); how far the recorded episode
#: went (the done row).
_ADDED = {
    "denoise/person_wrong",
    "reward/policy_accuracy",
    "reward/policy_rank_corr",
    "eval/learned_return_mean",
    "eval/policy_episode_distance_m",
    "eval/policy_episode_seconds",
}


def test_the_smoke_run_logs_what_it_logged_before_the_redesign(smoke_run: Path) -> None:
    """Same flags and seed, same run : every row has the keys it had; steps, label
    counts and rounds are equal; the rows of the random warm-up (before --learning-starts)
    agree to float tolerance. Later floats pass through JAX's CPU kernels, whose summation
    order differs between CPUs, so only their presence and finiteness are pinned there."""
    before = json.loads(PINNED.read_text())
    now = rows(smoke_run)
    assert len(now) == len(before)
    for old, new in zip(before, now, strict=True):
        keys = {k for k in old if not k.startswith(_TIMING)}
        assert keys == {k for k in new if not k.startswith(_TIMING)} - _ADDED, old["step"]
        warmup = old["step"] < 400  # no JAX has run yet
        for key in sorted(keys):
            a, b = old[key], new[key]
            if isinstance(a, int) or a is None:  # bools and counts
                assert a == b, (old["step"], key, a, b)
            elif warmup:
                assert b == pytest.approx(a, rel=1e-4, abs=1e-6), (old["step"], key, a, b)
            else:
                assert isinstance(b, float) and (b == b) == (a == a), (old["step"], key)
