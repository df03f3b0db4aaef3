"""Clip rendering: a real Hopper segment re-rendered from its saved states to a playable MP4."""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from gapref.envs import make_env, sim_state
from gapref.render import ClipRenderer
from gapref.types import Segment

# Its module fixtures are costly: every test of this file runs in one test process.
pytestmark = pytest.mark.xdist_group("render")

H = 20


def hopper_segment(seed: int, length: int = H) -> Segment:
    """``length`` steps of Hopper-v5 under small random actions (small so it does not fall)."""
    env = make_env("Hopper-v5")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows: dict[str, list[np.ndarray]] = {"obs": [], "act": [], "rew": [], "state": []}
    for _ in range(length):
        act = rng.uniform(-0.3, 0.3, size=env.action_space.shape).astype(np.float32)
        rows["state"].append(sim_state(env))
        rows["obs"].append(obs)
        rows["act"].append(act)
        obs, reward, terminated, truncated, _ = env.step(act)
        rows["rew"].append(np.float32(reward))
        assert not (terminated or truncated), "the test segment must not end early"
    env.close()
    return Segment(
        obs=np.asarray(rows["obs"], dtype=np.float32),
        act=np.asarray(rows["act"], dtype=np.float32),
        true_reward=np.asarray(rows["rew"], dtype=np.float32),
        sim_state=np.asarray(rows["state"], dtype=np.float64),
    )


def top_level_boxes(path: Path) -> list[tuple[str, int]]:
    """``(type, byte offset)`` of each top-level MP4 box."""
    data = path.read_bytes()
    boxes, offset = [], 0
    while offset + 8 <= len(data):
        size, kind = struct.unpack(">I4s", data[offset : offset + 8])
        if size == 1:  # 64-bit size follows the type
            size = struct.unpack(">Q", data[offset + 8 : offset + 16])[0]
        boxes.append((kind.decode("latin-1"), offset))
        if size == 0:  # box runs to the end of the file
            break
        offset += size
    return boxes


@pytest.fixture(scope="module")
def renderer() -> Iterator[ClipRenderer]:
    """One frame per env step (no display-rate stride), to check the drawing itself."""
    with ClipRenderer("Hopper-v5", max_fps=None) as r:
        yield r


@pytest.fixture(scope="module")
def segment() -> Segment:
    return hopper_segment(seed=0)


@pytest.fixture(scope="module")
def short(segment: Segment) -> Segment:
    """The first 3 steps: software rendering takes tens of milliseconds a frame."""
    return Segment(
        obs=segment.obs[:3],
        act=segment.act[:3],
        true_reward=segment.true_reward[:3],
        sim_state=segment.sim_state[:3],
    )


@pytest.fixture(scope="module")
def frames(renderer: ClipRenderer, segment: Segment) -> np.ndarray:
    return renderer.render_frames(segment)


def test_frames_show_the_robot_moving(frames: np.ndarray) -> None:
    assert frames.shape == (H, 240, 320, 3)
    assert frames.dtype == np.uint8
    assert frames.std() > 10  # a scene, not a blank buffer
    change = np.abs(np.diff(frames.astype(np.int16), axis=0)).mean(axis=(1, 2, 3))
    assert (change > 0).all(), change


def test_renders_are_deterministic(
    renderer: ClipRenderer, segment: Segment, frames: np.ndarray
) -> None:
    # Rendered after the whole segment: the camera keeps no state from the frames before.
    np.testing.assert_array_equal(renderer.render_frames(segment), frames)


def test_two_renderers_in_one_process_do_not_disturb_each_other(
    renderer: ClipRenderer, short: Segment, frames: np.ndarray
) -> None:
    # Another renderer's OpenGL context becomes current when it is created and its objects
    # are freed on close; neither may leave this renderer drawing black.
    with ClipRenderer("Hopper-v5", shadow_size=1024) as other:
        assert other.render_frames(short).std() > 10
        np.testing.assert_array_equal(renderer.render_frames(short), frames[:3])
    np.testing.assert_array_equal(renderer.render_frames(short), frames[:3])


def test_write_mp4_plays_in_a_browser(
    renderer: ClipRenderer, segment: Segment, tmp_path: Path
) -> None:
    path = renderer.write_mp4(segment, tmp_path / "clip.mp4")
    assert path == tmp_path / "clip.mp4"
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]  # no temporary left behind

    frames = iio.imread(path, plugin="FFMPEG", index=None)
    assert frames.shape == (H, 240, 320, 3)
    meta = iio.immeta(path, plugin="FFMPEG")
    assert meta["codec"] == "h264"
    assert meta["fps"] == pytest.approx(125)  # Hopper's dt = 0.008 s: real time

    boxes = top_level_boxes(path)
    kinds = [kind for kind, _ in boxes]
    assert boxes[0] == ("ftyp", 0)
    offsets = dict(reversed(boxes))  # first offset of each kind
    assert offsets["moov"] < offsets["mdat"], kinds  # +faststart


def test_render_pair_writes_both_clips(
    renderer: ClipRenderer, short: Segment, tmp_path: Path
) -> None:
    first, second = renderer.render_pair(short, short, (tmp_path / "l.mp4", tmp_path / "r.mp4"))
    assert (first.name, second.name) == ("l.mp4", "r.mp4")
    assert iio.imread(first, plugin="FFMPEG", index=None).shape[0] == 3
    assert second.stat().st_size > 0


def test_odd_clip_size_is_refused() -> None:
    with pytest.raises(ValueError, match="321x240"):
        ClipRenderer("Hopper-v5", width=321)


def test_a_clip_is_drawn_at_a_display_rate_in_real_time(
    segment: Segment, frames: np.ndarray, tmp_path: Path
) -> None:
    """By default every 5th of Hopper's 125 steps a second is drawn, played at 25 frames a
    second: the same frames as one per step would give at those steps, the same duration."""
    with ClipRenderer("Hopper-v5") as display:
        assert display.stride == 5 and display.fps == pytest.approx(25.0)
        np.testing.assert_array_equal(display.render_frames(segment), frames[::5])
        path = display.write_mp4(segment, tmp_path / "clip.mp4")
    played = iio.imread(path, plugin="FFMPEG", index=None)
    assert played.shape == (-(-H // 5), 240, 320, 3)
    fps = iio.immeta(path, plugin="FFMPEG")["fps"]
    assert fps == pytest.approx(25.0) and len(played) / fps == pytest.approx(H * 0.008, abs=0.04)
    with ClipRenderer("HalfCheetah-v5") as slow:  # 20 steps a second: every step is drawn
        assert slow.stride == 1 and slow.fps == pytest.approx(20.0)
    with pytest.raises(ValueError, match="max_fps 0 is not accepted"):
        ClipRenderer("Hopper-v5", max_fps=0)


def test_shadows_are_off_by_default_and_drawn_when_asked(segment: Segment) -> None:
    """With shadows the light's shadow map shades the floor and the robot: the drawings
    differ over much of the picture; the default is the cheaper one without."""
    with ClipRenderer("Hopper-v5", max_fps=None) as plain:
        without = plain.render_frames(segment)[0].astype(np.float64)
    with ClipRenderer("Hopper-v5", max_fps=None, shadows=True) as shaded:
        with_shadows = shaded.render_frames(segment)[0].astype(np.float64)
    changed = np.abs(with_shadows - without).max(axis=-1) > 10
    assert changed.mean() > 0.2  # a fifth of the picture or more, not a rounding difference


def test_reflections_are_off_by_default_and_drawn_when_asked(segment: Segment) -> None:
    """The floor mirrors the robot only when asked: the mirrored robot changes the floor
    below it (~0.7% of the picture), where a second drawing without it changes nothing."""
    with ClipRenderer("Hopper-v5", max_fps=None) as plain:
        without = plain.render_frames(segment)[0].astype(np.float64)
        again = plain.render_frames(segment)[0].astype(np.float64)
    with ClipRenderer("Hopper-v5", max_fps=None, reflections=True) as mirrored:
        with_reflection = mirrored.render_frames(segment)[0].astype(np.float64)
    assert np.array_equal(again, without)
    changed = np.abs(with_reflection - without).max(axis=-1) > 3
    assert changed.mean() > 0.003, changed.mean()


def test_the_web_teachers_clips_follow_its_clip_settings(segment: Segment, tmp_path: Path) -> None:
    """--clip-fps reaches the renderer process: at 12.5 frames a second Hopper's clips draw
    every 10th step, and play in real time."""
    import time

    from gapref.data.store import PreferenceStore
    from gapref.teachers import ClipConfig, WebTeacher

    with PreferenceStore(tmp_path / "prefs.sqlite") as store:
        ids = store.add_segments([segment, segment])
        query = store.add_query(ids[0], ids[1], round=0)
        teacher = WebTeacher("Hopper-v5", tmp_path, store, clips=ClipConfig(clip_fps=12.5))
        teacher.ask([query], [(segment, segment)])
        # The left clip comes from the renderer, the right one from its helper: both follow.
        clips = [tmp_path / "clips" / f"{query}_{side}.mp4" for side in "ab"]
        deadline = time.monotonic() + 60.0
        while not all(c.exists() for c in clips) and time.monotonic() < deadline:
            time.sleep(0.1)
        teacher.close()
    for clip in clips:
        played = iio.imread(clip, plugin="FFMPEG", index=None)
        assert len(played) == -(-H // 10)
        assert iio.immeta(clip, plugin="FFMPEG")["fps"] == pytest.approx(12.5)


def test_a_cheetah_hundreds_of_metres_on_still_runs_on_a_drawn_floor() -> None:
    """HalfCheetah-v5's floor is drawn out to 40 m; a clip's is wider, with checkers of the
    same size: 200 m on, the ground under the cheetah is still a checkerboard, not a void."""
    env = make_env("HalfCheetah-v5")
    env.reset(seed=0)
    start = sim_state(env)
    env.close()
    far = start.copy()
    far[0] = 200.0  # rootx
    renderer = ClipRenderer("HalfCheetah-v5", width=160, height=120)
    near_frame, far_frame = renderer.render_frames(np.stack([start, far]))
    renderer.close()
    ground = slice(80, 120)  # the bottom third: floor under the robot

    def contrast(frame: np.ndarray) -> float:
        return float(frame[ground].astype(float).std())

    assert contrast(far_frame) > 40  # black and white checkers (a void is one grey)
    assert contrast(far_frame) == pytest.approx(contrast(near_frame), rel=0.5)
