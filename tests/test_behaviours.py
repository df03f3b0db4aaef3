"""Behaviours: scores on hand-made states, a user's function from a file, a run taught one,
and one sentence for each bad --behaviour-fn."""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

from gapref.behaviours import BEHAVIOURS, load_behaviour_fn
from gapref.cli import main
from gapref.config import behaviour_of, train_config
from gapref.data.store import PreferenceStore
from gapref.envs import make_env

NO_OBS = np.zeros(1)


def episode_measure(name: str, qpos: np.ndarray, qvel: np.ndarray, steps: int) -> float:
    """The behaviour's success measure over ``steps`` steps held in one hand-made state."""
    behaviour = BEHAVIOURS[name]
    assert behaviour.progress is not None
    data = SimpleNamespace(qpos=qpos, qvel=qvel)
    return sum(behaviour.progress(NO_OBS, np.zeros(3), NO_OBS, data) for _ in range(steps))


def test_a_torso_turned_once_backward_counts_one_backflip_and_forward_counts_minus_one() -> None:
    dt = make_env("Hopper-v5").unwrapped.dt  # type: ignore[attr-defined]
    steps = 100
    turning = np.zeros(6)
    turning[2] = -2 * math.pi / (steps * dt)  # a whole turn backward in ``steps`` steps
    qpos = np.array([0.0, 1.25, 0.0, 0.0, 0.0, 0.0])
    assert episode_measure("hopper-backflip", qpos, turning, steps) == pytest.approx(1.0)
    assert episode_measure("hopper-backflip", qpos, -turning, steps) == pytest.approx(-1.0)
    # A turn back while up, then one forward lying on the floor: the torso has not turned,
    # and neither the measure nor the score counts a backflip.
    lying = np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    rocked = episode_measure("hopper-backflip", qpos, turning, steps) + episode_measure(
        "hopper-backflip", lying, -turning, steps
    )
    assert rocked == pytest.approx(0.0)
    score = BEHAVIOURS["hopper-backflip"].score
    paid = [
        score(NO_OBS, np.zeros(3), NO_OBS, SimpleNamespace(qpos=q, qvel=v))
        for q, v in [(qpos, turning), (lying, -turning)]
    ]
    assert steps * sum(paid) <= 1e-9
    # The walker's flip is forward: the same backward turn counts minus one.
    walker_q, walker_v = np.zeros(9), np.zeros(9)
    walker_q[1], walker_v[2] = 1.25, turning[2]
    assert episode_measure("walker-flip", walker_q, walker_v, steps) == pytest.approx(-1.0)


def test_rocking_the_walkers_torso_scores_no_more_than_standing_still_and_a_flip_more() -> None:
    # The rocking URLB's one-sided score paid its own ceiling for: forward at 8 rad/s for 13
    # steps, snapped back at 26 rad/s for 4, no turn at all.
    flip = BEHAVIOURS["walker-flip"]
    qpos = np.zeros(9)
    qpos[1] = 1.25

    def summed(rates: list[float]) -> float:
        total = 0.0
        for rate in rates:
            qvel = np.zeros(9)
            qvel[2] = rate
            total += flip.score(NO_OBS, np.zeros(6), NO_OBS, SimpleNamespace(qpos=qpos, qvel=qvel))
        return total

    rocking, still, flipping = [8.0] * 13 + [-26.0] * 4, [0.0] * 17, [5.0] * 17
    assert sum(rocking) == 0.0
    assert summed(rocking) <= summed(still) < summed(flipping)


@pytest.mark.parametrize("name", ["hopper-backflip", "walker-flip"])
def test_no_sequence_of_poses_that_ends_unturned_outscores_holding_those_poses_still(
    name: str,
) -> None:
    # A flip score must pay for turning, not for rocking: whatever the heights and pitches
    # along the way, spin that sums to no turn scores at most what the same poses held still
    # score. (Paying backward spin only while the hopper is up fails this.)
    behaviour, rng = BEHAVIOURS[name], np.random.default_rng(0)
    width = 6 if name.startswith("hopper") else 9
    for _ in range(200):
        steps = int(rng.integers(4, 40))
        rates = rng.normal(0.0, 10.0, steps)
        rates -= rates.mean()
        spun = still = 0.0
        for rate in rates:
            qpos, qvel = np.zeros(width), np.zeros(width)
            qpos[1], qpos[2], qvel[2] = rng.uniform(0.1, 1.4), rng.uniform(-math.pi, math.pi), rate
            act = np.zeros(width - 3)
            spun += behaviour.score(NO_OBS, act, NO_OBS, SimpleNamespace(qpos=qpos, qvel=qvel))
            qvel[2] = 0.0
            still += behaviour.score(NO_OBS, act, NO_OBS, SimpleNamespace(qpos=qpos, qvel=qvel))
        assert spun <= still + 1e-9


def test_standing_still_runs_no_metres_backward_and_a_second_at_one_metre_a_second_runs_one() -> (
    None
):
    dt = make_env("HalfCheetah-v5").unwrapped.dt  # type: ignore[attr-defined]
    still, backward = np.zeros(9), np.zeros(9)
    backward[0] = -1.0
    per_second = round(1 / dt)
    assert episode_measure("cheetah-run-backward", np.zeros(9), still, per_second) == 0.0
    measure = episode_measure("cheetah-run-backward", np.zeros(9), backward, per_second)
    assert measure == pytest.approx(1.0)


def test_jumping_near_the_start_scores_above_standing_and_counts_airborne_seconds() -> None:
    jump = BEHAVIOURS["hopper-jump-in-place"]
    still = np.zeros(6)
    standing = SimpleNamespace(qpos=np.array([0.0, 1.25, 0, 0, 0, 0]), qvel=still)
    up = SimpleNamespace(qpos=np.array([0.0, 1.6, 0, 0, 0, 0]), qvel=still)
    away = SimpleNamespace(qpos=np.array([2.0, 1.6, 0, 0, 0, 0]), qvel=still)
    drifting = SimpleNamespace(qpos=standing.qpos, qvel=np.array([1.5, 0, 0, 0, 0, 0]))
    act = np.zeros(3)
    assert jump.score(NO_OBS, act, NO_OBS, up) > jump.score(NO_OBS, act, NO_OBS, standing)
    assert jump.score(NO_OBS, act, NO_OBS, drifting) < jump.score(NO_OBS, act, NO_OBS, standing)
    assert jump.progress is not None
    assert jump.progress(NO_OBS, act, NO_OBS, up) > 0.0
    assert jump.progress(NO_OBS, act, NO_OBS, standing) == 0.0
    assert jump.progress(NO_OBS, act, NO_OBS, away) == 0.0  # airborne, but 2 m from the start


def test_the_wrapped_env_returns_the_score_and_keeps_the_envs_reward_beside_it() -> None:
    behaviour = BEHAVIOURS["cheetah-run-backward"]
    plain, wrapped = make_env("HalfCheetah-v5"), make_env("HalfCheetah-v5", behaviour=behaviour)
    plain.reset(seed=4)
    wrapped.reset(seed=4)
    act = np.full(6, 0.5, np.float32)
    for _ in range(10):
        _, env_reward, *_ = plain.step(act)
        _, score, _, _, info = wrapped.step(act)
        assert info["env_reward"] == pytest.approx(float(env_reward))
        speed = float(wrapped.unwrapped.data.qvel[0])  # type: ignore[attr-defined]
        assert score == pytest.approx(-speed - 0.1 * float(np.sum(act**2)))
    # The backflip's env may not end an episode when the torso tips over.
    hopper = make_env("Hopper-v5", behaviour=BEHAVIOURS["hopper-backflip"])
    assert hopper.unwrapped._terminate_when_unhealthy is False  # type: ignore[attr-defined]


USER_FILE = '''
import gymnasium as gym
import numpy as np

def cart_left(obs, action, next_obs, data):
    """Keep the cart left of the middle: InvertedPendulum's reward says nothing of where."""
    return -float(data.qpos[0])
'''


def users_env(tmp_path: Path, env_id: str) -> gym.Env:
    """``env_id`` scored by USER_FILE's ``cart_left``, loaded from a file as a user's is."""
    path = tmp_path / "mine.py"
    path.write_text(USER_FILE)
    env = make_env(env_id, behaviour=load_behaviour_fn(f"{path}:cart_left", env_id))
    env.reset(seed=0)
    return env


def test_a_users_function_from_a_file_scores_every_step(tmp_path: Path) -> None:
    env = users_env(tmp_path, "InvertedPendulum-v5")
    for _ in range(5):
        _, score, _, _, info = env.step(np.array([0.3], np.float32))
        assert score == -float(env.unwrapped.data.qpos[0])  # type: ignore[attr-defined]
        assert info["env_reward"] == 1.0  # the env's own: alive


def test_a_users_function_keeps_the_envs_own_episode_length(tmp_path: Path) -> None:
    env = users_env(tmp_path, "Reacher-v5")
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        assert not terminated
        steps += 1
    assert steps == 50  # Reacher-v5's own time limit, not a behaviour's default


def test_a_run_taught_a_users_behaviour_labels_and_evaluates_by_its_score(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The oracle's labels, the evaluation and the report read the behaviour's score; the env's
    reward is kept beside it."""
    path = tmp_path / "mine.py"
    path.write_text(USER_FILE)
    out = tmp_path / "run"
    argv = ["train", "--env", "InvertedPendulum-v5", "--behaviour-fn", f"{path}:cart_left"]
    argv += ["--steps", "600", "--num-envs", "1", "--learning-starts", "200"]
    argv += ["--labels-initial", "20", "--labels-per-round", "10", "--feedback-every", "200"]
    argv += ["--segment-length", "10", "--eval-every", "600", "--eval-episodes", "2"]
    argv += ["--log-every", "200", "--nets", "tiny"]
    argv += ["--no-progress", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["behaviour_fn"] == f"{path}:cart_left"

    with PreferenceStore(out / "prefs.sqlite", readonly=True) as store:
        labels = store.label_history()
        ids = [int(row["query_id"]) for row in labels if row["p"] in (0.0, 1.0)]
        truth = store.true_return_differences(ids)
        said = np.array([row["p"] for row in labels if row["p"] in (0.0, 1.0)])
        # each segment's "true reward" is the behaviour's score: the cart's position
        segments = [store.segment(i) for i in range(1, 6)]
    assert len(ids) >= 20
    assert np.all((truth > 0) == (said == 1.0)), "the oracle prefers the higher score"
    for seg in segments:  # stored rewards are -x of the cart after each step, not the env's 1
        assert np.all(seg.true_reward <= 1.0) and not np.allclose(seg.true_reward, 1.0)

    evals = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    last = [r for r in evals if "eval/return_mean" in r][-1]
    assert "eval/env_return_mean" in last and "eval/measure_mean" in last
    assert last["eval/measure_mean"] == pytest.approx(last["eval/return_mean"])  # no measure
    report = (out / "report.md").read_text()
    assert "| Behaviour |" in report and "Final return on the env's own reward" in report
    # The report opens with the learned policy: a strip of frames and its clip.
    assert report.split("## Summary")[0].count("](policy.") == 2
    assert (out / "policy.png").stat().st_size > 1000 and (out / "policy.mp4").is_file()


def test_a_named_behaviour_picks_its_env_and_its_task() -> None:
    cfg = train_config(behaviour="cheetah-run-backward", method="behaviour-reward")
    assert cfg.env == "HalfCheetah-v5"
    from gapref.config import task_of

    assert task_of(cfg) == BEHAVIOURS["cheetah-run-backward"].task
    behaviour = behaviour_of(cfg)
    assert behaviour is not None and behaviour.name == "cheetah-run-backward"


BAD_FILES = {
    "two_args.py": "def score(obs, action):\n    return 0.0\n",
    "nan.py": "def score(obs, action, next_obs, data):\n    return float('nan')\n",
    "text.py": "def score(obs, action, next_obs, data):\n    return 'high'\n",
    "raises.py": "def score(obs, action, next_obs, data):\n    raise KeyError('torso')\n",
    "broken.py": "def score(obs, action, next_obs, data)\n    return 0.0\n",
    "not_fn.py": "score = 3\n",
}


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("{dir}/two_args.py:score", "does not take the four arguments"),
        ("{dir}/nan.py:score", "scored a step nan; a score must be a finite float"),
        ("{dir}/text.py:score", "a score must be a finite float"),
        ("{dir}/raises.py:score", "fails on a step (KeyError"),
        ("{dir}/broken.py:score", "fails to import (SyntaxError"),
        ("{dir}/not_fn.py:score", "is a int, not a function"),
        ("{dir}/two_args.py:missing", "has no 'missing'"),
        ("{dir}/absent.py:score", "is not a file"),
        ("{dir}/two_args.py", "give path/to/file.py:NAME or module:NAME"),
        ("no_such_module_here:score", "module 'no_such_module_here' fails to import"),
    ],
)
def test_each_bad_behaviour_fn_is_one_sentence_and_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], spec: str, expected: str
) -> None:
    for name, text in BAD_FILES.items():
        (tmp_path / name).write_text(text)
    argv = ["train", "--env", "InvertedPendulum-v5", "--steps", "6000"]
    argv += ["--behaviour-fn", spec.format(dir=tmp_path), "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["--behaviour", "moonwalk"], "--behaviour 'moonwalk' is unknown; accepted: cheetah-run"),
        (["--behaviour", "walker-flip", "--env", "Hopper-v5"], "runs on Walker2d-v5, not --env"),
        (["--behaviour", "walker-flip", "--method", "real-reward"], "use --method behaviour-"),
        (["--method", "behaviour-reward"], "name one with --behaviour"),
    ],
)
def test_a_behaviour_that_does_not_fit_the_run_is_one_sentence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], expected: str
) -> None:
    assert main(["train", *argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


def test_the_docs_behaviour_object_loads_with_its_own_env_settings_and_measure(
    tmp_path: Path,
) -> None:
    """docs/behaviours.md's Behaviour example, as written there."""
    doc = (Path(__file__).parents[1] / "docs" / "behaviours.md").read_text()
    block = next(b for b in doc.split("```python")[1:] if "forward_roll = Behaviour(" in b)
    (tmp_path / "mine.py").write_text(block.split("```")[0])
    behaviour = load_behaviour_fn(f"{tmp_path / 'mine.py'}:forward_roll", "Hopper-v5")
    assert behaviour.name == "forward-roll" and behaviour.measure == "turns per episode"
    env = make_env(behaviour.env, behaviour=behaviour)
    assert env.unwrapped._terminate_when_unhealthy is False  # type: ignore[attr-defined]
    env.reset(seed=0)
    _, score, _, _, info = env.step(env.action_space.sample())
    pitch_rate = float(env.unwrapped.data.qvel[2])  # type: ignore[attr-defined]
    assert score == pitch_rate and info["behaviour_progress"] == pytest.approx(
        pitch_rate * 0.008 / 6.283
    )
