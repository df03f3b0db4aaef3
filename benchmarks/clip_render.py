"""Clip rendering: seconds until both clips of a query are ready, by renderer setting.

Renders the two Hopper-v5 segments of one query, by default of the labeling page's length
(~1.5 s, 188 steps), to 320x240 H.264 MP4s (render plus encoding, what the labeling page
waits for), same command, with: MuJoCo's default shadow map (the model's
``vis.quality.shadowsize``, 4096) and one frame per env step; the reduced map (256); the
reduced map without multisampling; that at a display rate (every 5th of Hopper's 125 steps a
second, played at 25 fps); that without shadows; what the labeling page renders, that
without the floor's reflection too; and that at ``--clip-fps 18``. The target is ≤ 1 s per
pair. The last lines are ``speedup=<default / reduced>`` and ``seconds_per_pair=<the
labeling page's setting>``.

    python benchmarks/clip_render.py [--steps 188] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import save  # type: ignore[import-not-found]

from gapref.envs import make_env, sim_state
from gapref.feedback.config import FeedbackConfig, segment_length_of
from gapref.render import ClipRenderer
from gapref.types import Segment

ENV = "Hopper-v5"


#: Each setting's anti-aliasing (None: the model's 4x), frame-rate cap (None: every step),
#: shadows and floor reflection; the shadow map is the model's own (4096) for "default", 256
#: for the rest.
SETTINGS: dict[str, tuple[int | None, float | None, bool, bool]] = {
    "default": (None, None, True, True),
    "reduced": (None, None, True, True),
    "reduced_no_msaa": (0, None, True, True),
    "display_rate": (0, 30.0, True, True),
    # The labeling page before reflections were turned off.
    "reflections_on": (0, 30.0, False, True),
    # What the labeling page renders (teachers/web.py): ClipRenderer's defaults.
    "labeling_page": (0, 30.0, False, False),
    # gapref train --teacher web --clip-fps 18: every 7th Hopper step, 17.9 frames a second.
    "clip_fps_18": (0, 18.0, False, False),
}


def rollout_segment(steps: int, seed: int) -> Segment:
    """``steps`` states under random actions. A fall starts a new episode inside the segment,
    which a real segment never does but which costs the renderer the same."""
    env = make_env(ENV)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    states, acts = [], []
    for _ in range(steps):
        states.append(sim_state(env))
        act = env.action_space.sample()
        acts.append(act)
        _, _, terminated, truncated, _ = env.step(act)
        if terminated or truncated:
            env.reset()
    env.close()
    obs_size = env.observation_space.shape[0]  # type: ignore[index]
    return Segment(
        obs=np.zeros((steps, obs_size), dtype=np.float32),
        act=np.asarray(acts, dtype=np.float32),
        true_reward=np.zeros(steps, dtype=np.float32),
        sim_state=np.asarray(states),
    )


def time_pair(
    shadow_size: int,
    multisamples: int | None,
    pair: tuple[Segment, Segment],
    repeats: int,
    max_fps: float | None = None,
    shadows: bool = True,
    reflections: bool = True,
) -> dict[str, float]:
    """Median seconds to render and encode both clips of ``pair``, and the two parts."""
    started = time.perf_counter()
    renderer = ClipRenderer(
        ENV,
        shadow_size=shadow_size,
        multisamples=multisamples,
        max_fps=max_fps,
        shadows=shadows,
        reflections=reflections,
    )
    setup = time.perf_counter() - started
    render_s, encode_s = [], []
    with renderer, tempfile.TemporaryDirectory() as tmp:
        renderer.render_pair(*pair, (Path(tmp) / "warmup_a.mp4", Path(tmp) / "warmup_b.mp4"))
        for i in range(repeats):
            render = encode = 0.0
            # What render_pair does, timed in its two parts.
            for j, segment in enumerate(pair, start=1):
                started = time.perf_counter()
                frames = renderer.render_frames(segment)
                render += time.perf_counter() - started
                started = time.perf_counter()
                renderer.encode_mp4(frames, Path(tmp) / f"q{i}_{j}.mp4")
                encode += time.perf_counter() - started
            render_s.append(render)
            encode_s.append(encode)
    total = [r + e for r, e in zip(render_s, encode_s, strict=True)]
    return {
        "shadow_size": shadow_size,
        "multisamples": multisamples if multisamples is not None else -1,
        "seconds_per_pair": statistics.median(total),
        "render_seconds_per_pair": statistics.median(render_s),
        "encode_seconds_per_pair": statistics.median(encode_s),
        "setup_seconds": setup,
        "shadows": shadows,
        "reflections": reflections,
        "max_fps": max_fps if max_fps is not None else -1,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--steps", type=int, default=None, help="steps per segment (default: the web default)"
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed pairs per setting")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--settings",
        default=",".join(SETTINGS),
        help=f"comma-separated settings to time (default: all of {', '.join(SETTINGS)})",
    )
    args = parser.parse_args()
    chosen = [name.strip() for name in args.settings.split(",") if name.strip()]
    unknown = sorted(set(chosen) - set(SETTINGS))
    if unknown or not chosen:
        parser.error(
            f"--settings {args.settings!r} is not accepted; use some of {', '.join(SETTINGS)}"
        )
    probe = make_env(ENV)
    if args.steps is None:
        dt = probe.unwrapped.dt  # type: ignore[attr-defined]
        args.steps = segment_length_of(FeedbackConfig(teacher="web"), dt)
    pair = (rollout_segment(args.steps, args.seed), rollout_segment(args.steps, args.seed + 1))
    default_shadow = int(probe.unwrapped.model.vis.quality.shadowsize)  # type: ignore[attr-defined]
    probe.close()

    shadow = {"default": default_shadow}
    results = {
        name: time_pair(
            shadow.get(name, 256),
            multisamples,
            pair,
            args.repeats,
            max_fps=fps,
            shadows=shadows,
            reflections=reflections,
        )
        for name, (multisamples, fps, shadows, reflections) in SETTINGS.items()
        if name in chosen
    }
    speedup = (
        results["default"]["seconds_per_pair"] / results["reduced"]["seconds_per_pair"]
        if {"default", "reduced"} <= set(results)
        else float("nan")
    )
    for name, r in results.items():
        print(
            f"{name:16s} shadow={r['shadow_size']:5d} msaa={r['multisamples']:2d} "
            f"fps<={r['max_fps']:g} shadows={r['shadows']!s:5s} "
            f"reflections={r['reflections']!s:5s}  "
            f"{r['seconds_per_pair']:.3f} s/pair  (render {r['render_seconds_per_pair']:.3f}, "
            f"encode {r['encode_seconds_per_pair']:.3f}; renderer setup {r['setup_seconds']:.2f} s)"
        )
    name = "clip_render" if set(chosen) == set(SETTINGS) else "clip_render_" + "+".join(chosen)
    path = save(
        name,
        {"args": vars(args), "env": ENV, "results": results, "speedup": speedup},
    )
    print(json.dumps({"saved": str(path)}))
    print(f"speedup={speedup:.2f}")
    last = results["labeling_page"] if "labeling_page" in results else list(results.values())[-1]
    print(f"seconds_per_pair={last['seconds_per_pair']:.3f}")


if __name__ == "__main__":
    main()
