"""``build(cfg)``: a run's parts (envs, learner, replay buffer, store, reward model, feedback
loop with its teacher and discriminator) made from its config, and the policy rebuilt from a
checkpoint for ``gapref eval``."""

from __future__ import annotations

import dataclasses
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
from gapref.config import (
    Schedule,
    TrainConfig,
    learner_of,
    net_sizes,
    resolve_schedule,
    run_dir,
    task_of,
    to_json,
)
from gapref.envs import make_env, make_vec_env, sim_state
from gapref.feedback import FeedbackLoop, LabelerRouter, RouterConfig
from gapref.learn.agent import SAC
from gapref.learn.discriminator import Discriminator, DiscriminatorConfig
from gapref.learn.reward_model import RewardModel, RewardModelConfig
from gapref.learn.sac import SACConfig
from gapref.presets import LEARNERS
from gapref.replay import ReplayBuffer
from gapref.rundir import RunDir
from gapref.segments import SELECTORS
from gapref.store import PreferenceStore
from gapref.teachers import TeacherContext, make_teacher


@dataclass
class Parts:
    """What a run is made of (:func:`build`); the training loop owns none of it."""

    cfg: TrainConfig
    schedule: Schedule
    rundir: RunDir
    rng: np.random.Generator
    envs: gym.vector.SyncVectorEnv
    eval_env: gym.Env[Any, Any]
    act_space: gym.spaces.Box
    obs_dim: int
    sac: SAC
    buffer: ReplayBuffer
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
            "sac_config": sac_config(self.cfg),
        }


def build(
    cfg: TrainConfig, console: Console, resume: bool, should_stop: Any = lambda: False
) -> Parts:
    """Make every part of the run ``cfg`` describes (writing its config unless resuming).

    ``should_stop``: polled by a teacher that waits (the person at the labeling page).
    """
    # The learner is saved resolved, so a resumed run keeps it whatever a later default says.
    cfg = dataclasses.replace(cfg, learner=learner_of(cfg))
    schedule = resolve_schedule(cfg)
    out = run_dir(cfg)
    rundir = RunDir(out)
    rundir.checkpoints.mkdir(parents=True, exist_ok=True)
    if not resume:
        rundir.write_config(to_json(cfg) | {"schedule": to_json(schedule)})
    rng = np.random.default_rng(cfg.seed)

    envs = make_vec_env(cfg.env, cfg.num_envs)
    eval_env = make_env(cfg.env)
    obs_dim = int(np.prod(envs.single_observation_space.shape or ()))
    act_space = envs.single_action_space
    assert isinstance(act_space, gym.spaces.Box), "gapref needs a continuous action space"
    act_dim = int(np.prod(act_space.shape))
    state_dim = sim_state(envs.envs[0]).shape[0]
    capacity = max(1, min(cfg.buffer_size, cfg.steps) // cfg.num_envs)
    parts = Parts(
        cfg=cfg,
        schedule=schedule,
        rundir=rundir,
        rng=rng,
        envs=envs,
        eval_env=eval_env,
        act_space=act_space,
        obs_dim=obs_dim,
        sac=SAC(obs_dim, act_space.low, act_space.high, sac_config(cfg), jax.random.key(cfg.seed)),
        buffer=ReplayBuffer(capacity, cfg.num_envs, obs_dim, act_dim, state_dim),
        store=PreferenceStore(rundir.prefs),
    )
    if schedule.uses_preferences:
        _build_feedback(parts, act_dim, console, should_stop)
    return parts


def _build_feedback(parts: Parts, act_dim: int, console: Console, should_stop: Any) -> None:
    """The reward model, the teacher (and the labeling page), the discriminator and its
    router, and the feedback loop over them."""
    cfg, schedule = parts.cfg, parts.schedule
    parts.reward_model = RewardModel(
        parts.obs_dim,
        act_dim,
        seed=cfg.seed + 1,
        config=RewardModelConfig(
            ensemble_size=schedule.ensemble_size,
            hidden=net_sizes(cfg).reward,
            lr=cfg.reward_lr,
            crop_min=schedule.crop_min,
            pseudo_threshold=schedule.pseudo_threshold,
            pseudo_weight=cfg.pseudo_label_weight,
            unlabeled_ratio=cfg.unlabeled_ratio,
        ),
    )
    teacher = make_teacher(
        schedule.teacher,  # type: ignore[arg-type]
        TeacherContext(
            store=parts.store,
            rng=parts.rng,
            env_id=cfg.env,
            run_dir=parts.rundir.path,
            console=console,
            should_stop=should_stop,
            knobs={
                "beta": cfg.teacher_beta,
                "gamma": cfg.teacher_gamma,
                "eps_mistake": cfg.teacher_eps_mistake,
                "eps_skip": cfg.teacher_eps_skip,
                "eps_equal": cfg.teacher_eps_equal,
                "seconds_per_label": cfg.seconds_per_label,
            },
        ),
    )
    if schedule.teacher == "web":
        parts.page = start_labeling_page(cfg, parts.rundir.path, parts.store, console)
    discriminator = router = None
    if schedule.discriminator:
        discriminator = Discriminator(
            parts.obs_dim,
            act_dim,
            seed=cfg.seed + 2,
            config=DiscriminatorConfig(
                hidden=net_sizes(cfg).discriminator, label_form=cfg.discriminator_label
            ),
        )
        router = LabelerRouter(router_config(cfg, schedule))
    parts.feedback = FeedbackLoop(
        schedule=schedule,
        cfg=cfg,
        buffer=parts.buffer,
        store=parts.store,
        teacher=teacher,
        selector=SELECTORS[schedule.query_selection](),
        reward_model=parts.reward_model,
        rng=parts.rng,
        discriminator=discriminator,
        router=router,
        run_dir=parts.rundir.path,
    )


def router_config(cfg: TrainConfig, schedule: Schedule) -> RouterConfig:
    return RouterConfig(
        human_initial=schedule.initial,
        human_budget=schedule.human_budget,
        trust_accuracy=cfg.trust_accuracy,
        confidence=cfg.gan_confidence,
        unsure_to_human=cfg.unsure_to_human,
        audits_per_round=cfg.audits_per_round,
        drift_threshold=cfg.drift_threshold,
        person_mistake_rate=cfg.person_mistake_rate,
        audit_reserve=min(
            int(round(cfg.audit_reserve * schedule.human_budget)),
            max(0, schedule.human_budget - schedule.initial),
        ),
        finetune_size=cfg.finetune_size,
    )


def start_labeling_page(
    cfg: TrainConfig, out: Path, store: PreferenceStore, console: Console
) -> tuple[Any, threading.Thread]:
    """Serve the labeling page beside training, in a thread; prints its URL.

    The page's thread uses the trainer's own store: one store per process (gapref.store).
    """
    from gapref.web.app import page_url, run_in_thread  # FastAPI only for web runs

    token = secrets.token_urlsafe(16)
    server, thread = run_in_thread(
        out, cfg.host, cfg.port, token, task_of(cfg), cfg.allow_remote, store=store
    )
    console.print(f"Label at {page_url(cfg.host, cfg.port, token)}")
    RunDir(out).write_status(phase="training", env_step=0, steps=cfg.steps)
    return server, thread


def sac_config(cfg: TrainConfig) -> SACConfig:
    sizes = net_sizes(cfg)
    learner = LEARNERS[learner_of(cfg)]
    return SACConfig(
        preference_weight=cfg.preference_weight,
        actor_hidden=sizes.actor,
        critic_hidden=sizes.critic,
        gamma=cfg.gamma,
        tau=cfg.tau,
        lr=learner.lr if cfg.lr is None else cfg.lr,
        crossq=learner.crossq,
        policy_delay=learner.policy_delay,
        adam_b1=learner.adam_b1,
        critic_lr=cfg.critic_lr,
        init_alpha=cfg.init_alpha,
        autotune_alpha=cfg.autotune_alpha,
        batch_size=cfg.batch_size,
    )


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
