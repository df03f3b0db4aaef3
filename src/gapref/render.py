"""Re-render a segment from its saved MuJoCo states to the MP4 clip a person labels.

One :class:`ClipRenderer` per env id holds one env and its offscreen OpenGL context (creating
a context takes about a second with software rendering), puts the env into each saved state
of a :class:`~gapref.types.Segment` and reads back a frame.

Camera. Gymnasium 1.4's ``MujocoRenderer`` renders ``rgb_array`` through a *free* camera:
when the env asks for no camera it resolves ``camera_id`` to -1, and
``OffScreenViewer.render`` then resets ``cam.type`` to ``mjCAMERA_FREE`` on every frame, so
the ``trackbodyid`` in the env's ``default_camera_config`` is ignored and the camera looks at
a fixed point while the robot walks out of the picture. We keep that free camera (its
distance, azimuth and elevation from the env's ``default_camera_config``) and move its
look-at point each frame to the robot: ``x`` and ``y`` of the root body's subtree centre of
mass (body 1, the torso of the locomotion envs), ``z`` held at the env's default height. The
view is then a function of the saved state alone: both clips of a pair are framed the same
way relative to the robot, a re-render gives the same frames, and a hop or a fall shows as
the robot moving against a still floor (MuJoCo's ``mjCAMERA_TRACKING`` would follow ``z``
too, hiding the height of a hop). Envs whose camera config tracks the world
(``trackbodyid`` 0 or -1: the pendulums, Reacher, Pusher) keep their fixed camera.

Speed. Software rendering (Mesa llvmpipe behind EGL) spends most of a frame on the shadow
map: MuJoCo's default is 4096² texels, which the labeling page's 320x240 clips do not need.
``vis.quality.shadowsize`` is read when the ``MjrContext`` is created (at gymnasium's first
``render``), so it is set right after ``gym.make``, before that first render.
"""

from __future__ import annotations

import os

# Before mujoco/gymnasium pick an OpenGL backend: EGL works headless with Mesa; OSMesa may be
# missing.
os.environ.setdefault("MUJOCO_GL", "egl")

import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import imageio  # noqa: E402
import numpy as np  # noqa: E402
from gymnasium.envs.mujoco.mujoco_rendering import OffScreenViewer  # noqa: E402

from gapref.envs import set_sim_state  # noqa: E402
from gapref.types import Segment  # noqa: E402

#: Body whose subtree centre of mass the camera follows: the first body below the world, the
#: root of the robot in Gymnasium's MuJoCo locomotion envs.
ROOT_BODY = 1


class ClipRenderer:
    """Renders segments of one env id to frames and MP4 clips.

    Args:
        env_id: Gymnasium MuJoCo env id, e.g. ``"Hopper-v5"``.
        width, height: clip size in pixels; even, as H.264 with ``yuv420p`` needs.
        shadow_size: side of the shadow map in texels (MuJoCo's default is 4096, which makes
            software rendering several times slower for no visible gain at this size).
        multisamples: MSAA samples of the offscreen buffer; ``None`` keeps the model's value
            (4 for the Gymnasium envs). 0 roughly halves the time of a software-rendered frame
            at the cost of jagged edges.
    """

    def __init__(
        self,
        env_id: str,
        width: int = 320,
        height: int = 240,
        shadow_size: int = 256,
        multisamples: int | None = None,
    ) -> None:
        if width <= 0 or height <= 0 or width % 2 or height % 2:
            raise ValueError(
                f"clip size {width}x{height} is not accepted; width and height must be "
                "positive and even (H.264 with yuv420p), e.g. 320x240"
            )
        self.env_id = env_id
        self.width = width
        self.height = height
        self.env = gym.make(env_id, render_mode="rgb_array", width=width, height=height)
        unwrapped = self.env.unwrapped
        self.model = unwrapped.model  # type: ignore[attr-defined]
        self.data = unwrapped.data  # type: ignore[attr-defined]
        # Read once when the MjrContext is created, i.e. at the first render() below.
        self.model.vis.quality.shadowsize = shadow_size
        if multisamples is not None:
            self.model.vis.quality.offsamples = multisamples
        #: Frames per second of real time: one frame per env step.
        self.fps = round(1.0 / unwrapped.dt)  # type: ignore[attr-defined]

        # Gymnasium refuses render() before reset(); the first render creates the context.
        self.env.reset(seed=0)
        mujoco_renderer = unwrapped.mujoco_renderer  # type: ignore[attr-defined]
        self.env.render()
        self._viewer: OffScreenViewer | None = mujoco_renderer._get_viewer("rgb_array")
        self.camera = self._viewer.cam
        #: The look-at point gymnasium set from the env's camera config (or its own default).
        self._base_lookat = np.array(self.camera.lookat, dtype=np.float64)
        cam_config = mujoco_renderer.default_cam_config or {}
        self._follow = int(cam_config.get("trackbodyid", ROOT_BODY)) > 0 and (
            self.model.nbody > ROOT_BODY
        )

    # ------------------------------------------------------------------------------- frames

    def render_frames(self, segment: Segment) -> np.ndarray:
        """``[H, height, width, 3]`` uint8: the frame before each step of ``segment``."""
        if self._viewer is None:
            raise RuntimeError(f"this {self.env_id} ClipRenderer is closed; make a new one")
        # Each renderer has its own OpenGL context and gymnasium only makes one current when
        # it is created; another renderer in this process may have made its own current since.
        self._viewer.make_context_current()
        frames = np.empty((segment.length, self.height, self.width, 3), dtype=np.uint8)
        for t, state in enumerate(segment.sim_state):
            set_sim_state(self.env, state)  # runs mj_forward, so subtree_com is current
            self._aim_camera()
            frames[t] = np.asarray(self.env.render())
        return frames

    def _aim_camera(self) -> None:
        lookat = self._base_lookat.copy()
        if self._follow:
            lookat[:2] = self.data.subtree_com[ROOT_BODY, :2]
        self.camera.lookat[:] = lookat

    # --------------------------------------------------------------------------------- clips

    def write_mp4(self, segment: Segment, path: Path) -> Path:
        """Write ``segment`` as an H.264 MP4 at real-time speed; return ``path``.

        The clip is written beside ``path`` under a temporary name and renamed into place, so
        a half-written file is never served. ``+faststart`` puts the index (``moov``) before
        the frames (``mdat``), so a browser starts playing before the whole file arrives.
        """
        path = Path(path)
        frames = self.render_frames(segment)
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
                ffmpeg_params=["-movflags", "+faststart"],
                # Even sizes need no padding for yuv420p; 16 would make imageio resize 320x240's
                # neighbours such as 330x250.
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
        self, first: Segment, second: Segment, directory: Path, stem: str
    ) -> tuple[Path, Path]:
        """Write the two clips of a query as ``{stem}_1.mp4`` and ``{stem}_2.mp4``."""
        directory = Path(directory)
        return (
            self.write_mp4(first, directory / f"{stem}_1.mp4"),
            self.write_mp4(second, directory / f"{stem}_2.mp4"),
        )

    def close(self) -> None:
        """Free the OpenGL context; call it (or use ``with``) before dropping a renderer."""
        if self._viewer is None:
            return
        # MuJoCo's MjrContext frees its framebuffers in whichever OpenGL context is current.
        # Left to the garbage collector, that is another renderer's context, whose objects
        # carry the same ids, and that renderer then draws black frames. Free it in its own.
        self._viewer.make_context_current()
        self._viewer.con.free()
        self.env.close()
        self._viewer = None

    def __enter__(self) -> ClipRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
