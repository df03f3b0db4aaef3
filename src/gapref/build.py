"""``build(cfg)``: a run's parts (envs, learner, replay buffer, store, reward model, feedback
loop with its teacher and discriminator) made from its config, and the policy rebuilt from a
checkpoint for ``gapref eval``."""

from __future__ import annotations

import secrets
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import numpy as np
from rich.console import Console

from gapref import checkpoint
from gapref.config import TrainConfig, behaviour_of, override, run_dir, task_of, to_json
from gapref.data.segments import SELECTORS
from gapref.data.store import PreferenceStore
from gapref.envs import make_env, make_vec_env, sim_state
from gapref.feedback import FeedbackLoop, LabelerRouter
from gapref.feedback.config import feedback_every_of, segment_length_of
from gapref.preference.discriminator import Discriminator
from gapref.preference.reward_model import RewardModel
from gapref.rl.agent import SAC
from gapref.rl.replay import LearnerReplayBuffer
from gapref.rundir import RunDir
from gapref.teachers import TeacherContext, make_teacher, needs_of
from gapref.versions import changed_versions, installed_versions


@dataclass
class Parts:
    """What a run is made of (:func:`build`); the training loop owns none of it."""

    cfg: TrainConfig
    rundir: RunDir
    rng: np.random.Generator
    envs: gym.vector.SyncVectorEnv
    eval_env: gym.Env[Any, Any]
    act_space: gym.spaces.Box
    obs_dim: int
    sac: SAC
    buffer: LearnerReplayBuffer
    store: PreferenceStore
    reward_model: RewardModel | None = None
    feedback: FeedbackLoop | None = None
    page: tuple[Any, threading.Thread] | None = None
    """The labeling page's server and thread (``--teacher web`` only)."""

    def policy_state(self) -> dict[str, object]:
        """What ``gapref eval`` needs to rebuild the policy."""
        return {
            "sac": self.sac.state_dict(),
            "obs_dim": self.obs_dim,
            "act_low": self.act_space.low,
            "act_high": self.act_space.high,
            "sac_config": self.cfg.sac,
        }


def build(
    cfg: TrainConfig, console: Console, resume: bool, should_stop: Any = lambda: False
) -> Parts:
    """Make every part of the run ``cfg`` describes (writing its config unless resuming).

    ``should_stop``: polled by a teacher that waits (the person at the labeling page).
    """
    out = run_dir(cfg)
    rundir = RunDir(out)
    rundir.checkpoints.mkdir(parents=True, exist_ok=True)
    behaviour = behaviour_of(cfg)
    envs = make_vec_env(cfg.env, cfg.num_envs, behaviour)
    eval_env = make_env(cfg.env, behaviour=behaviour)
    dt = float(eval_env.unwrapped.dt)  # type: ignore[attr-defined]
    time_limit = eval_env.spec.max_episode_steps if eval_env.spec else None
    cfg = override(
        cfg,
        segment_length=segment_length_of(cfg.feedback, dt, time_limit),
        feedback_every=feedback_every_of(cfg.feedback, time_limit),
    )
    if not resume:
        # Every setting, presets resolved: a resumed run keeps them whatever a later default says.
        rundir.write_config(to_json(cfg))
        rundir.write_versions(installed_versions())
    elif changed := changed_versions(rundir.read_versions(), installed_versions()):
        console.print(
            f"[yellow]{out} started on other versions ({', '.join(changed)}): "
            "its later steps run on a different simulator or learner than its first."
        )
    rng = np.random.default_rng(cfg.seed)
    obs_dim = int(np.prod(envs.single_observation_space.shape or ()))
    act_space = envs.single_action_space
    assert isinstance(act_space, gym.spaces.Box), "gapref needs a continuous action space"
    act_dim = int(np.prod(act_space.shape))
    state_dim = sim_state(envs.envs[0]).shape[0]
    capacity = max(1, min(cfg.buffer_size, cfg.steps) // cfg.num_envs)
    parts = Parts(
        cfg=cfg,
        rundir=rundir,
        rng=rng,
        envs=envs,
        eval_env=eval_env,
        act_space=act_space,
        obs_dim=obs_dim,
        sac=SAC(obs_dim, act_space.low, act_space.high, cfg.sac, jax.random.key(cfg.seed)),
        buffer=LearnerReplayBuffer(capacity, cfg.num_envs, obs_dim, act_dim, state_dim),
        store=PreferenceStore(rundir.prefs),
    )
    if cfg.feedback.uses_preferences:
        _build_feedback(parts, act_dim, console, should_stop)
    return parts


def _build_feedback(parts: Parts, act_dim: int, console: Console, should_stop: Any) -> None:
    """The reward model, the teacher (and the labeling page), the discriminator and its
    router, and the feedback loop over them."""
    cfg = parts.cfg
    parts.reward_model = RewardModel(parts.obs_dim, act_dim, seed=cfg.seed + 1, config=cfg.reward)
    teacher = make_teacher(
        cfg.feedback.teacher,  # type: ignore[arg-type]
        TeacherContext(
            store=parts.store,
            rng=parts.rng,
            env_id=cfg.env,
            run_dir=parts.rundir.path,
            console=console,
            should_stop=should_stop,
            knobs=cfg.knobs,
            clips=cfg.clips,
        ),
    )
    if needs_of(cfg.feedback.teacher).page:
        parts.page = start_labeling_page(cfg, parts.rundir.path, parts.store, console)
    discriminator = router = None
    if cfg.feedback.discriminator:
        discriminator = Discriminator(
            parts.obs_dim, act_dim, seed=cfg.seed + 2, config=cfg.discriminator
        )
        fb = cfg.feedback
        rounds = fb.rounds_in(cfg.steps, cfg.learning_starts, cfg.num_envs)
        router = LabelerRouter(cfg.router, fb.labels_initial, fb.human_budget, rounds)
    parts.feedback = FeedbackLoop(
        config=cfg.feedback,
        learning_starts=cfg.learning_starts,
        buffer=parts.buffer,
        store=parts.store,
        teacher=teacher,
        selector=SELECTORS[cfg.feedback.query_selection](),
        reward_model=parts.reward_model,
        rng=parts.rng,
        discriminator=discriminator,
        router=router,
        run_dir=parts.rundir.path,
    )


def start_labeling_page(
    cfg: TrainConfig, out: Path, store: PreferenceStore, console: Console
) -> tuple[Any, threading.Thread]:
    """Serve the labeling page beside training, in a thread; prints its URL.

    The page's thread uses the trainer's own store: one store per process (gapref.data.store).
    """
    from gapref.web.app import page_url, run_in_thread  # FastAPI only for web runs

    token = secrets.token_urlsafe(16)
    server, thread = run_in_thread(
        out,
        cfg.page.host,
        cfg.page.port,
        token,
        task_of(cfg),
        cfg.page.allow_remote,
        store=store,
        second_opinions=cfg.page.second_opinions,
    )
    console.print(f"Label at {page_url(cfg.page.host, cfg.page.port, token)}")
    RunDir(out).write_status(phase="training", env_step=0, steps=cfg.steps)
    return server, thread


def load_policy(run: Path, name: str = "final") -> SAC:
    """The SAC learner saved in ``run/checkpoints/<name>.ckpt`` (final, latest or previous).

    Raises:
        CheckpointError: one sentence, for a checkpoint of another gapref (the torch one).
    """
    state = checkpoint.read(RunDir(run).checkpoint(name, checkpoint.SUFFIX))
    sac = SAC(
        state["obs_dim"],
        state["act_low"],
        state["act_high"],
        state["sac_config"],
        jax.random.key(0),
    )
    sac.load_state_dict(state["sac"])
    return sac
