"""The DeepMind Control Suite through Shimmy's ids: a flat observation, 1000-step episodes,
saved states that restore and render, a run through every phase, a bad id in one sentence."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gapref.cli import main
from gapref.envs import make_env, set_sim_state, sim_state

WALK = "dm_control/walker-walk-v0"


def test_a_suite_task_observes_one_vector_and_ends_by_time_after_1000_steps() -> None:
    env = make_env(WALK)
    obs, _ = env.reset(seed=0)
    # walker-walk observes orientations (14), height (1) and velocity (9), flattened.
    assert obs.shape == env.observation_space.shape == (24,)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert 0.0 <= reward <= 1.0  # the suite's rewards lie in [0, 1]
        steps += 1
    assert steps == 1000 and truncated and not terminated
    env.close()


def test_a_saved_state_puts_the_physics_back_where_it_was() -> None:
    env = make_env(WALK)
    env.reset(seed=1)
    for _ in range(20):
        env.step(env.action_space.sample())
    saved = sim_state(env)
    for _ in range(20):
        env.step(env.action_space.sample())
    assert not np.allclose(sim_state(env), saved)  # it moved on
    set_sim_state(env, saved)
    assert np.array_equal(sim_state(env), saved)
    env.close()


def test_clips_of_a_suite_segment_show_the_walker_move() -> None:
    from gapref.render import ClipRenderer

    env = make_env(WALK)
    env.reset(seed=2)
    states = []
    for _ in range(60):
        states.append(sim_state(env))
        env.step(env.action_space.sample())
    env.close()
    renderer = ClipRenderer(WALK, width=160, height=120)
    frames = renderer.render_frames(np.stack(states))
    renderer.close()
    # walker-walk steps at 40 Hz: every 2nd state drawn at 20 frames a second (<= 30).
    assert renderer.fps == pytest.approx(20.0) and frames.shape == (30, 120, 160, 3)
    assert frames.std() > 10  # a scene, not a blank
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 1  # it moved


@pytest.mark.parametrize(
    ("env_id", "said"),
    [
        ("dm_control/walker-wlk-v0", "'dm_control/walker-wlk-v0' is not a DeepMind Control Suite"),
        ("dm_control/CmuHumanoidRunGaps-v0", "a task of dm_control's locomotion library"),
    ],
)
def test_a_bad_suite_id_is_one_sentence_and_status_2(
    env_id: str, said: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["train", "--env", env_id, "--steps", "6000"]) == 2
    err = capsys.readouterr().err.strip()
    assert said in err and "e.g. dm_control/walker-walk-v0" in err
    assert "Traceback" not in err and len(err.splitlines()) <= 3


@pytest.mark.slow
def test_a_short_run_on_a_suite_task_goes_through_every_phase(tmp_path: Path) -> None:
    """A preference run on walker-walk: the person's labels, the reward fits, the evaluation,
    the report with the policy's clip (from its saved states)."""
    out = tmp_path / "run"
    flags = [
        "--env", WALK, "--method", "human-100", "--steps", "900", "--num-envs", "1",
        "--learning-starts", "300", "--labels-initial", "20", "--labels-per-round", "10",
        "--feedback-every", "300", "--eval-every", "900", "--eval-episodes", "1",
        "--segment-length", "20", "--nets", "tiny", "--no-progress", "--out", str(out),
    ]  # fmt: skip
    assert main(["train", *flags]) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    rounds = [r for r in rows if "feedback/round" in r]
    assert [r["feedback/labels_total"] for r in rounds] == [20, 30, 40]
    evals = [r for r in rows if "eval/return_mean" in r]
    assert evals and 0.0 <= evals[-1]["eval/return_mean"] <= 1000.0
    assert np.load(out / "policy_states.npy").shape[0] == 1000  # an episode of the time limit
    report = (out / "report.md").read_text()
    assert f"# {WALK} — human-100" in report and (out / "policy.mp4").stat().st_size > 1000


def test_a_grid_keeps_a_suite_task_in_one_directory_and_tabulates_it_by_its_id(
    tmp_path: Path,
) -> None:
    from gapref.config import run_dir, train_config
    from gapref.experiments.aggregate import find_cells
    from gapref.experiments.reproduce import ReproduceConfig, cells

    grid = ReproduceConfig(envs=WALK, methods="real-reward", seeds=1, out=tmp_path / "grid")
    (cell,) = cells(grid)
    where = run_dir(cell)
    assert where == tmp_path / "grid" / "dm_control-walker-walk-v0" / "real-reward" / "s0"
    where.mkdir(parents=True)
    (where / "config.json").write_text(json.dumps({"env": WALK, "method": "real-reward"}))
    (where / "metrics.jsonl").write_text('{"step": 1000, "eval/return_mean": 30.0}\n')
    assert find_cells(grid.out) == {WALK: {"real-reward": {0: where}}}
    # A run of its own, without --out, is one directory under runs/ too.
    assert run_dir(train_config(env=WALK, method="real-reward")) == Path(
        "runs/dm_control-walker-walk-v0-real-reward-s0"
    )


def test_a_users_behaviour_scores_a_suite_task_from_its_physics(tmp_path: Path) -> None:
    """--behaviour-fn on walker-walk: the score is the user's function of the task's MuJoCo
    data (here the torso's height, qpos[0] of the walker's root), the task's reward beside it."""
    from gapref.behaviours import load_behaviour_fn
    from gapref.envs import model_and_data

    path = tmp_path / "mine.py"
    path.write_text("def tall(obs, action, next_obs, data):\n    return float(data.qpos[0])\n")
    env = make_env(WALK, behaviour=load_behaviour_fn(f"{path}:tall", WALK))
    env.reset(seed=0)
    for _ in range(5):
        _, score, _, _, info = env.step(env.action_space.sample())
        assert score == float(model_and_data(env)[1].qpos[0])
        assert 0.0 <= info["env_reward"] <= 1.0
    env.close()
