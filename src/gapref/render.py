"""Re-render a segment from its saved MuJoCo states to the MP4 clip a person labels.

One :class:`ClipRenderer` per env id holds one env and one offscreen OpenGL context (creating
a context takes about half a second with software rendering), puts the env into each saved
state of a :class:`~gapref.types.Segment` and reads back a frame.

Drawing. Frames come from ``mujoco.Renderer`` on the env's own model and data rather than
from ``env.render()``: Gymnasium 1.4's ``OffScreenViewer`` reads the depth buffer back with
every frame (about a third of a frame's time under software rendering with multisampling)
and makes its OpenGL context current only when it is created, so a second renderer in the
same process (another env id, or the benchmark's second setting) made the first draw into
the wrong context, and freeing one made the other draw black. ``mujoco.Renderer`` reads
colour only, makes its context current on every frame and frees its objects in its own
context.

Camera. Gymnasium's ``rgb_array`` camera is a *free* camera: ``OffScreenViewer.render``
resets ``cam.type`` to ``mjCAMERA_FREE`` on every frame, so the ``trackbodyid`` of the env's
``default_camera_config`` is ignored and the camera stares at a fixed point while the robot
walks out of the picture. We build the same free camera (MuJoCo's default free camera, then
the env's ``default_camera_config``: distance, elevation, azimuth, look-at) and move its
look-at point each frame to the robot: ``x`` and ``y`` of the root body's subtree centre of
mass (body 1, the torso of the locomotion envs), ``z`` held at the configured height. The
view is then a function of the saved state alone: both clips of a pair are framed the same
way relative to the robot, a re-render gives the same frames, and a hop or a fall shows as
the robot moving against a still floor (``mjCAMERA_TRACKING`` would follow ``z`` too and
hide the height of a hop). Envs whose camera config tracks the world (``trackbodyid`` 0 or
-1: the pendulums, Pusher) keep a fixed camera.

Speed. Software rendering (Mesa llvmpipe behind EGL) spends most of a frame on the shadow
map, 4096² texels by default, which 320x240 clips do not need, and on 4x multisampling.
MuJoCo reads ``vis.quality.shadowsize`` and ``offsamples`` when the ``MjrContext`` is
created, so both are set on the model before the ``mujoco.Renderer`` is made. And a clip is
drawn at a display rate, not at the simulation's: Hopper steps at 125 Hz, so every 4th saved
state is drawn and the clip plays them at 31.25 frames a second, still in real time (a
quarter of the frames to render and to encode).
"""

from __future__ import annotations

import os

# Before mujoco picks an OpenGL backend: EGL works headless with Mesa; OSMesa may be missing.
os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
import tempfile  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import imageio  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gapref import dmc  # noqa: E402
from gapref.envs import model_and_data, set_sim_state  # noqa: E402
from gapref.rundir import RunDir  # noqa: E402

# imageio starts ffmpeg with subprocess (fork, then exec at once), which is safe beside JAX's
# threads; JAX warns about every fork all the same, once per clip writer.
warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
from gapref.types import Segment  # noqa: E402

#: Body whose subtree centre of mass the camera follows: the first body below the world, the
#: root of the robot in Gymnasium's MuJoCo locomotion envs.
ROOT_BODY = 1


FLOOR_METRES = 2000.0
"""Half the side of the floor a clip draws: a plane collides everywhere, but MuJoCo draws it
only out to its size (HalfCheetah-v5's: 40 m, which a running cheetah passes in ten seconds,
after which it runs on nothing)."""


def _widen_floor(model: mujoco.MjModel) -> None:
    """Draw every plane of ``model`` (the renderer's own copy) out to :data:`FLOOR_METRES`, its
    checkers the same size: what the physics does is unchanged, as a plane's size only bounds
    its drawing."""
    for geom in range(model.ngeom):
        half = float(model.geom_size[geom, 0])
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_PLANE or not 0 < half < FLOOR_METRES:
            continue
        scale = FLOOR_METRES / half
        model.geom_size[geom, :2] *= scale
        material = model.geom_matid[geom]
        if material >= 0 and not model.mat_texuniform[material]:
            model.mat_texrepeat[material] *= scale  # repeats over the plane: as many more


class ClipRenderer:
    """Renders segments of one env id to frames and MP4 clips.

    Args:
        env_id: Gymnasium MuJoCo env id, e.g. ``"Hopper-v5"``, or a Control Suite id
            (``"dm_control/walker-walk-v0"``, drawn by the task's first camera).
        width, height: clip size in pixels; even, as H.264 with ``yuv420p`` needs.
        shadow_size: side of the shadow map in texels (MuJoCo's default, 4096, makes a
            software-rendered frame about 2x slower for no visible gain at this size).
        multisamples: MSAA samples per pixel; ``None`` keeps the model's value (4 for the
            Gymnasium envs). 0 halves the time of a software-rendered frame again, at the
            cost of jagged edges.
        max_fps: the most frames a second a clip shows: every ``stride``-th step is drawn,
            the least stride that keeps to this rate (``None``: every step).
        shadows: cast the lights' shadows. Off, software rendering takes 0.6x the
            time (benchmarks/clip_render.py) and the robot stays as easy to follow.
        reflections: mirror the robot in the floor. MuJoCo draws a reflective floor by
            drawing the scene a second time, mirrored; off, a software-rendered frame takes
            ~0.6x the time, and the checkered floor still shows each hop and fall.
    """

    def __init__(
        self,
        env_id: str,
        width: int = 320,
        height: int = 240,
        shadow_size: int = 256,
        multisamples: int | None = None,
        max_fps: float | None = 30.0,
        shadows: bool = False,
        reflections: bool = False,
    ) -> None:
        if width <= 0 or height <= 0 or width % 2 or height % 2:
            raise ValueError(
                f"clip size {width}x{height} is not accepted; width and height must be "
                "positive and even (H.264 with yuv420p), e.g. 320x240"
            )
        if max_fps is not None and not max_fps > 0:
            raise ValueError(f"max_fps {max_fps!r} is not accepted; pass a positive rate or None")
        self.env_id = env_id
        self.width = width
        self.height = height
        suite = dmc.is_dmc(env_id)
        if suite:
            self.env = dmc.make(env_id)
        else:
            # width/height make Gymnasium grow the model's offscreen buffer to the clip size.
            self.env = gym.make(env_id, render_mode="rgb_array", width=width, height=height)
        unwrapped = self.env.unwrapped
        self.model, self.data = model_and_data(self.env)
        if suite:  # the offscreen buffer holds the clip
            self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
            self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        steps_per_second = 1.0 / unwrapped.dt  # type: ignore[attr-defined]
        #: Env steps between drawn frames, and the frames per second that play them in real time.
        self.stride = 1 if max_fps is None else max(1, math.ceil(steps_per_second / max_fps - 1e-9))
        self.fps = steps_per_second / self.stride

        _widen_floor(self.model)
        # Read when the MjrContext is created, i.e. by mujoco.Renderer below.
        self.model.vis.quality.shadowsize = shadow_size
        if multisamples is not None:
            self.model.vis.quality.offsamples = multisamples
        try:
            self._renderer: mujoco.Renderer | None = mujoco.Renderer(self.model, height, width)
        except (mujoco.FatalError, RuntimeError) as error:
            # mujoco picks its OpenGL backend from MUJOCO_GL once, when it is first imported.
            raise RuntimeError(
                f"cannot create an OpenGL context to render {env_id} clips ({error}); "
                "run with MUJOCO_GL=egl set, or import gapref.render before anything "
                f"imports mujoco (MUJOCO_GL is {os.environ.get('MUJOCO_GL')!r} now)"
            ) from error
        # Scene flags persist across update_scene calls: set once.
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(reflections)

        self.camera = mujoco.MjvCamera()
        if suite and self.model.ncam > 0:
            # The task's own first camera, as dm_control renders it (walker's and cheetah's
            # "side" follows the robot).
            self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self.camera.fixedcamid = 0
            self._follow = False
            return
        cam_config = (
            {} if suite else unwrapped.mujoco_renderer.default_cam_config or {}  # type: ignore[attr-defined]
        )
        mujoco.mjv_defaultFreeCamera(self.model, self.camera)
        for key, value in cam_config.items():
            if isinstance(value, np.ndarray):
                getattr(self.camera, key)[:] = value
            else:
                setattr(self.camera, key, value)
        # A free camera ignores trackbodyid; _aim_camera does the tracking.
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._base_lookat = np.array(self.camera.lookat, dtype=np.float64)
        self._follow = int(cam_config.get("trackbodyid", ROOT_BODY)) > 0 and (
            self.model.nbody > ROOT_BODY
        )

    # ------------------------------------------------------------------------------- frames

    def render_frames(self, clip: Segment | np.ndarray) -> np.ndarray:
        """``[ceil(H / stride), height, width, 3]`` uint8: the frame before every
        ``stride``-th step of a segment, or of every ``stride``-th of ``[H, S]`` saved
        simulator states (a whole episode, say)."""
        if self._renderer is None:
            raise RuntimeError(f"this {self.env_id} ClipRenderer is closed; make a new one")
        states = clip.sim_state if isinstance(clip, Segment) else np.asarray(clip)
        states = states[:: self.stride]
        frames = np.empty((len(states), self.height, self.width, 3), dtype=np.uint8)
        for t, state in enumerate(states):
            set_sim_state(self.env, state)  # runs mj_forward, so subtree_com is current
            self._aim_camera()
            self._renderer.update_scene(self.data, camera=self.camera)
            self._renderer.render(out=frames[t])
        return frames

    def _aim_camera(self) -> None:
        if self.camera.type == mujoco.mjtCamera.mjCAMERA_FIXED:
            return
        lookat = self._base_lookat.copy()
        if self._follow:
            lookat[:2] = self.data.subtree_com[ROOT_BODY, :2]
        self.camera.lookat[:] = lookat

    # --------------------------------------------------------------------------------- clips

    def write_mp4(self, clip: Segment | np.ndarray, path: Path) -> Path:
        """Render a segment (or ``[H, S]`` saved states) and write it as an MP4 clip (see
        :meth:`encode_mp4`)."""
        return self.encode_mp4(self.render_frames(clip), path)

    def encode_mp4(self, frames: np.ndarray, path: Path) -> Path:
        """Write ``[N, height, width, 3]`` uint8 frames as H.264 MP4 at real time (``fps``: one
        frame every ``stride`` env steps); return ``path``.

        The clip is written beside ``path`` under a temporary name and renamed into place, so
        a half-written file is never served. ``+faststart`` puts the index (``moov``) before
        the frames (``mdat``), so a browser starts playing before the whole file arrives.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".mp4")
        os.close(fd)
        tmp = Path(tmp_name)
        tmp.chmod(0o644)  # mkstemp's 0600 would hide the clip from a separate web server
        try:
            with imageio.get_writer(
                tmp,
                format="FFMPEG",  # type: ignore[arg-type]
                mode="I",
                fps=self.fps,
                codec="libx264",
                pixelformat="yuv420p",
                # veryfast halves the encoding of a short clip (~0.17 -> ~0.09 s) and keeps
                # the High profile every browser plays.
                ffmpeg_params=["-movflags", "+faststart", "-preset", "veryfast"],
                # Any even size encodes as is; the default of 16 would make imageio rescale.
                macro_block_size=2,
                ffmpeg_log_level="error",
            ) as writer:
                for frame in frames:
                    writer.append_data(frame)  # type: ignore[attr-defined]
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path

    def render_pair(
        self, first: Segment, second: Segment, paths: tuple[Path, Path]
    ) -> tuple[Path, Path]:
        """Write a query's two clips, the left (``first``) and the right, to ``paths``."""
        return self.write_mp4(first, paths[0]), self.write_mp4(second, paths[1])

    def close(self) -> None:
        """Free the OpenGL context (also done when the renderer is garbage collected)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.env.close()

    def __enter__(self) -> ClipRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


POLICY_CLIP_FPS = 20.0
"""At most this many frames a second in the report's clip: a whole episode (8 s of Hopper)
draws in a few seconds on a CPU."""


def write_policy_pictures(
    env_id: str, states: np.ndarray, clip: Path, strip: Path, frames: int = 6
) -> tuple[Path, Path]:
    """An episode's ``[H, S]`` saved states as an MP4 ``clip`` and a PNG ``strip`` of
    ``frames`` frames evenly spaced in time, left to right (what a report shows first)."""
    import matplotlib.image

    with ClipRenderer(env_id, max_fps=POLICY_CLIP_FPS) as renderer:
        drawn = renderer.render_frames(states)
        renderer.encode_mp4(drawn, clip)
    chosen = drawn[np.linspace(0, len(drawn) - 1, min(frames, len(drawn))).round().astype(int)]
    gap = np.full((chosen.shape[1], 4, 3), 255, np.uint8)
    row = np.concatenate([part for frame in chosen for part in (frame, gap)][:-1], axis=1)
    strip.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(strip, row)
    return clip, strip


def policy_pictures(run: RunDir, env_id: str) -> str | None:
    """Draw a finished run's saved episode (``policy_states.npy``) as its report's clip and
    strip of frames. None when drawn or when the run saved no episode; else why it could
    not be drawn (no OpenGL), for a note: the run keeps its report without them."""
    states = run.read_policy_states()
    if states is None:
        return None
    try:
        write_policy_pictures(env_id, states, run.policy_clip, run.policy_strip)
    except (RuntimeError, OSError) as err:
        return f"no clip of the learned policy in the report ({err})"
    return None
