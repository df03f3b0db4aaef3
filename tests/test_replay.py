"""Replay buffer: SAC batches, segments that respect episodes, relabeling."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gapref.data.replay import NoSegmentsError
from gapref.data.segments import sample_pairs
from gapref.rl.buffers import replay_add, sample_batch
from gapref.rl.replay import LearnerReplayBuffer


def filled_buffer(
    episode_lengths: list[int], terminal: bool, capacity: int = 500
) -> LearnerReplayBuffer:
    """One env copy; obs[0] is the global step, true reward 1 per step; episodes back to back."""
    buf = LearnerReplayBuffer(capacity, 1, 2, 1, 3)
    step = 0
    for length in episode_lengths:
        for t in range(length):
            last = t == length - 1
            obs = np.array([[step, t]], np.float32)
            act, ended = np.full((1, 1), 0.5, np.float32), np.array([last and terminal])
            buf.add(obs, act, np.ones(1), ended, obs + 1, np.full((1, 3), float(step)), [t])
            # The learner's columns, as the trainer's fused step writes them.
            buf.learner = replay_add(buf.learner, obs, act, np.zeros(1), ended, obs + 1)
            step += 1
    return buf


def test_segments_stay_inside_one_episode(rng: np.random.Generator) -> None:
    buf = filled_buffer([30, 12, 40, 25], terminal=False)
    for seg in buf.sample_segments(200, 10, rng):
        t = seg.obs[:, 1]
        assert np.array_equal(t, t[0] + np.arange(10))  # contiguous steps of one episode
        assert np.array_equal(seg.sim_state[:, 0], seg.obs[:, 0])


def test_same_episode_pairs_start_at_two_random_steps_of_one_episode(
    rng: np.random.Generator,
) -> None:
    """--same-episode-pairs: both segments of a query from one episode, starting at two
    different steps anywhere in a 30-step stretch, in either order (never
    always first and second half); without it, pairs mostly span two episodes."""
    buf = filled_buffer([30, 12, 40, 25], terminal=False)
    episode = np.cumsum([0, 30, 12, 40, 25])
    apart = []
    for a, b in sample_pairs(buf, 200, 6, rng, None, span=30):
        for seg in (a, b):
            assert np.array_equal(seg.obs[:, 1], seg.obs[0, 1] + np.arange(6))  # contiguous
        assert np.searchsorted(episode, a.obs[0, 0], "right") == np.searchsorted(
            episode, b.obs[0, 0], "right"
        )
        assert a.env_index == b.env_index
        apart.append(int(b.obs[0, 1] - a.obs[0, 1]))
    assert 0 not in apart and max(np.abs(apart)) <= 30 - 6
    assert min(apart) < 0 < max(apart)  # either order
    assert len(set(np.abs(apart))) >= 10  # at many distances, overlapping ones too
    episode = np.cumsum([0, 30, 12, 40, 25])
    spans = [
        np.searchsorted(episode, a.obs[0, 0], "right")
        != np.searchsorted(episode, b.obs[0, 0], "right")
        for a, b in sample_pairs(buf, 200, 6, rng, None)
    ]
    assert np.mean(spans) > 0.5


def test_a_same_episode_share_mixes_pairs_of_one_episode_with_pairs_of_two(
    rng: np.random.Generator,
) -> None:
    """--same-episode-share 0.4: 40 of 100 pairs from one episode, the other 60 of 6-step
    stretches of any two episodes (mostly two different ones)."""
    buf = filled_buffer([30, 12, 40, 25], terminal=False)
    episode = np.cumsum([0, 30, 12, 40, 25])
    pairs = sample_pairs(buf, 100, 6, rng, None, span=30, share=0.4)
    which = [
        (
            np.searchsorted(episode, a.obs[0, 0], "right"),
            np.searchsorted(episode, b.obs[0, 0], "right"),
        )
        for a, b in pairs
    ]
    one = [first == second for first, second in which]
    assert len(pairs) == 100 and all(one[:40])
    assert np.mean(one[40:]) < 0.5
    assert all(len(seg.obs) == 6 for pair in pairs for seg in pair)


def test_segment_reaching_a_fall_is_padded_with_the_terminal_state(
    rng: np.random.Generator,
) -> None:
    buf = filled_buffer([6, 6, 6], terminal=True)
    segs = buf.sample_segments(50, 10, rng)
    for seg in segs:
        real = int(seg.true_reward.sum())
        assert 1 <= real <= 6 and seg.length == 10
        # After the fall: the terminal observation held, zero action, zero reward.
        assert np.all(seg.act[real:] == 0) and np.all(seg.true_reward[real:] == 0)
        assert np.all(seg.obs[real:] == seg.obs[real - 1] + 1)


def test_time_limit_resets_are_not_padded(rng: np.random.Generator) -> None:
    buf = filled_buffer([6, 6, 6], terminal=False)  # truncated, not fallen
    with pytest.raises(NoSegmentsError, match="10-step"):
        buf.sample_segments(5, 10, rng)


def test_relabel_overwrites_the_learner_reward_only() -> None:
    buf = filled_buffer([50], terminal=False)
    buf.relabel(lambda obs, act: obs[:, 0] * 2 + act[:, 0])
    batch = sample_batch(buf.learner, jax.random.key(0), 64)
    np.testing.assert_allclose(batch.reward, batch.obs[:, 0] * 2 + 0.5)
    assert np.all(buf.true_reward[:50] == 1.0)  # the oracle's column is untouched


def test_the_host_and_the_learner_hold_the_same_rows_and_a_round_trip_keeps_both(
    rng: np.random.Generator,
) -> None:
    buf = filled_buffer([70, 70], terminal=True, capacity=100)
    np.testing.assert_array_equal(np.asarray(buf.learner.obs), buf.obs)
    np.testing.assert_array_equal(np.asarray(buf.learner.next_obs), buf.next_obs)
    back = LearnerReplayBuffer(100, 1, 2, 1, 3)
    back.load_state_dict(buf.state_dict())
    for name in ("obs", "act", "next_obs", "true_reward", "terminated", "sim_state"):
        np.testing.assert_array_equal(getattr(back, name), getattr(buf, name), err_msg=name)
    for name in ("obs", "reward", "terminal"):
        np.testing.assert_array_equal(
            np.asarray(getattr(back.learner, name)), np.asarray(getattr(buf.learner, name))
        )
    assert int(back.learner.pos) == int(buf.learner.pos) and back.steps_added == 140
    assert [s.obs[0, 0] for s in back.sample_segments(5, 10, np.random.default_rng(3))] == [
        s.obs[0, 0] for s in buf.sample_segments(5, 10, np.random.default_rng(3))
    ]


def test_circular_buffer_keeps_only_the_newest(rng: np.random.Generator) -> None:
    buf = filled_buffer([100, 100, 100], terminal=False, capacity=120)
    assert len(buf) == 120
    batch = sample_batch(buf.learner, jax.random.key(0), 256)
    assert float(jnp.min(batch.obs[:, 0])) >= 300 - 120
    for seg in buf.sample_segments(50, 20, rng):
        assert seg.obs[0, 0] >= 180 and np.all(np.diff(seg.obs[:, 1]) == 1)


def test_a_recent_share_of_each_batch_comes_from_the_newest_rows() -> None:
    """QPA's hybrid replay: the batch's last ``recent`` rows are among the ``recent_rows``
    newest, wrapped around the ring; the rest, and a batch without it, span the buffer."""
    buf = filled_buffer([100, 100, 100], terminal=False, capacity=120)  # obs[:, 0]: 180..299
    key = jax.random.key(0)
    batch = sample_batch(buf.learner, key, 256, recent=64, recent_rows=10)
    newest = np.asarray(batch.obs[-64:, 0])
    assert newest.min() >= 290 and newest.max() <= 299 and len(set(newest)) > 5
    older = np.asarray(batch.obs[:-64, 0])
    assert older.min() < 200 and older.max() >= 290  # the whole buffer, oldest to newest
    plain = sample_batch(buf.learner, key, 256)  # no recent share: as before, uniform
    assert float(jnp.mean(plain.obs[:, 0])) == pytest.approx(240, abs=6)
