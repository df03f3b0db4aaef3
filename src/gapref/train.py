"""``run(config)``: the paper's Algorithm 1, one banner comment per phase.

act in the envs (true reward kept aside) -> replay buffer
every feedback round: candidate pairs -> query selection -> teacher -> preference store
                      -> reward-model fit (eq. 5) -> relabel the replay buffer with r̂
SAC updates on r̂ (one gradient step per env step)
evaluate the deterministic policy on the true reward
"""

from __future__ import annotations

import fcntl
import math
import os
import secrets
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from gapref import checkpoint
from gapref.config import (
    LEARNERS,
    ConfigError,
    Schedule,
    TrainConfig,
    net_sizes,
    resolve_schedule,
    run_dir,
    task_of,
    to_json,
)
from gapref.envs import make_env, make_vec_env, sim_state, vec_sim_states
from gapref.feedback import FeedbackLoop, LabelerRouter, RouterConfig
from gapref.learn.agent import SAC
from gapref.learn.buffers import LabeledStates
from gapref.learn.discriminator import Discriminator, DiscriminatorConfig
from gapref.learn.reward_model import RewardModel, RewardModelConfig
from gapref.learn.sac import SACConfig
from gapref.metrics import (
    DONE,
    EVAL_LENGTH,
    EVAL_MEAN,
    EVAL_STD,
    STEPS_PER_SECOND,
    TRUE_RETURN_MEAN,
    WALL_SECONDS,
    MetricsLogger,
    check_finite,
)
from gapref.replay import ReplayBuffer, labeled_states
from gapref.rundir import RunDir
from gapref.segments import SELECTORS
from gapref.store import PreferenceStore
from gapref.teachers import TeacherContext, make_teacher


class StopRequest:
    """Ctrl-C asks the loop to stop at the end of the vector step, after a checkpoint.

    A second Ctrl-C interrupts at once (every label is already in the store).
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous: object = None

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)  # type: ignore[arg-type]


@dataclass(frozen=True)
class RunSummary:
    """What a finished run reports back."""

    run_dir: Path
    final_return: float
    labels: dict[str, int]
    human_seconds: float
    wall_seconds: float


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
    learner = LEARNERS[cfg.learner]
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


def evaluate(
    sac: SAC, env: gym.Env, episodes: int, seed: int, record: list[np.ndarray] | None = None
) -> dict[str, float]:
    """True-reward return of the deterministic policy over ``episodes`` episodes.

    ``record`` receives the MuJoCo state before every step of the first episode (for a video).
    """
    returns, lengths = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, length, done = 0.0, 0, False
        while not done:
            if record is not None and i == 0:
                record.append(sim_state(env))
            act = sac.act(obs[None], deterministic=True)[0]
            obs, reward, terminated, truncated, _ = env.step(act)
            total += float(reward)
            length += 1
            done = terminated or truncated
        returns.append(total)
        lengths.append(length)
    return {
        EVAL_MEAN: float(np.mean(returns)),
        EVAL_STD: float(np.std(returns)),
        EVAL_LENGTH: float(np.mean(lengths)),
    }


@contextmanager
def progress_bar(enabled: bool, total: int, console: Console) -> Iterator[Progress]:
    columns = [
        TextColumn("[bold]train"),
        BarColumn(),
        TextColumn("{task.completed:>7}/{task.total} steps"),
        TextColumn("{task.fields[sps]:>5.0f} steps/s"),
        TextColumn("eval {task.fields[ret]}"),
        TextColumn("labels {task.fields[labels]}"),
        TextColumn("{task.fields[phase]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    ]
    with Progress(*columns, console=console, disable=not enabled, transient=False) as progress:
        progress.add_task("train", total=total, sps=0.0, ret="-", labels=0, phase="")
        yield progress


@contextmanager
def exclusive(out: Path) -> Iterator[None]:
    """Hold ``out/run.lock`` for as long as a process trains in ``out``.

    A second process (a restarted grid while an old worker still runs, two ``--resume`` of
    one run) would interleave its writes with the first's; it is refused with one sentence
    instead. The lock is the kernel's (``flock``), so a killed process never leaves it held.
    """
    out.mkdir(parents=True, exist_ok=True)
    with RunDir(out).lock.open("a+", encoding="utf-8") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.seek(0)
            holder = lock.read().strip() or "unknown"
            raise ConfigError(
                f"{out} is in use by another gapref process (pid {holder}); stop that "
                f"process or wait for it to finish, then try again."
            ) from None
        lock.truncate(0)
        lock.write(f"{os.getpid()}\n")
        lock.flush()
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def run(cfg: TrainConfig, console: Console | None = None, resume: bool = False) -> RunSummary:
    """Train as ``cfg`` says, writing the run directory; ``cfg`` must have been validated.

    With ``resume``, the run continues from its newest complete checkpoint: every label in
    its store is kept and used, queries left pending are answered before new ones are made.
    ConfigError (one sentence) if another process is training in the same directory.
    """
    with exclusive(run_dir(cfg)):
        return _train(cfg, console, resume)


def _train(cfg: TrainConfig, console: Console | None, resume: bool) -> RunSummary:
    console = console or Console(stderr=True)
    started = time.monotonic()
    schedule = resolve_schedule(cfg)
    out = run_dir(cfg)
    rundir = RunDir(out)
    ckpt_dir = rundir.checkpoints
    ckpt_dir.mkdir(parents=True, exist_ok=True)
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
    n = cfg.num_envs
    capacity = max(1, min(cfg.buffer_size, cfg.steps) // n)

    sac = SAC(obs_dim, act_space.low, act_space.high, sac_config(cfg), jax.random.key(cfg.seed))
    buffer = ReplayBuffer(capacity, n, obs_dim, act_dim, state_dim)
    store = PreferenceStore(rundir.prefs)
    feedback: FeedbackLoop | None = None
    reward_model: RewardModel | None = None
    stop = StopRequest()
    page: tuple[Any, threading.Thread] | None = None  # the labeling page's server, thread
    if schedule.uses_preferences:
        reward_model = RewardModel(
            obs_dim,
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
                store=store,
                rng=rng,
                env_id=cfg.env,
                run_dir=out,
                console=console,
                should_stop=lambda: stop.requested,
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
            page = start_labeling_page(cfg, out, store, console)
        discriminator = router = None
        if schedule.discriminator:
            discriminator = Discriminator(
                obs_dim,
                act_dim,
                seed=cfg.seed + 2,
                config=DiscriminatorConfig(
                    hidden=net_sizes(cfg).discriminator, label_form=cfg.discriminator_label
                ),
            )
            router = LabelerRouter(router_config(cfg, schedule))
        feedback = FeedbackLoop(
            schedule=schedule,
            cfg=cfg,
            buffer=buffer,
            store=store,
            teacher=teacher,
            selector=SELECTORS[schedule.query_selection](),
            reward_model=reward_model,
            rng=rng,
            discriminator=discriminator,
            router=router,
            run_dir=out,
        )

    counters = {
        "vstep": 0,
        "next_eval": cfg.eval_every,
        "next_log": cfg.log_every,
        "next_checkpoint": cfg.checkpoint_every,
    }
    recent_returns: list[float] = []
    last_eval = float("nan")

    def policy_state() -> dict[str, object]:
        """What `gapref eval` needs to rebuild the policy."""
        return {
            "sac": sac.state_dict(),
            "obs_dim": obs_dim,
            "act_low": act_space.low,
            "act_high": act_space.high,
            "sac_config": sac_config(cfg),
        }

    def training_state() -> dict[str, object]:
        """Everything a resumed run needs, at the end of a vector step."""
        return policy_state() | {
            "step": counters["vstep"] * n,
            "counters": dict(counters),
            "last_eval": last_eval,
            "recent_returns": recent_returns[-100:],
            "buffer": buffer.state_dict(),
            "feedback": feedback.state_dict() if feedback else None,
            "rng": rng.bit_generator.state,
        }

    labeled: LabeledStates | None = None  # the eq. 8 term's states, once there are labels
    if resume:
        try:
            state, path = checkpoint.load(ckpt_dir)
        except checkpoint.IncompatibleCheckpoint:
            raise  # another gapref's run: say so rather than train it again from step 0
        except checkpoint.CheckpointError as err:
            console.print(f"[yellow]{err} Starting from step 0; the store's labels are kept.")
        else:
            counters.update(state["counters"])  # type: ignore[arg-type]
            last_eval = float(state.get("last_eval", float("nan")))  # type: ignore[arg-type]
            recent_returns.extend(state["recent_returns"])  # type: ignore[arg-type]
            sac.load_state_dict(state["sac"])  # type: ignore[arg-type]
            buffer.load_state_dict(state["buffer"])  # type: ignore[arg-type]
            if feedback is not None:
                feedback.load_state_dict(state["feedback"])  # type: ignore[arg-type]
            rng.bit_generator.state = state["rng"]
            console.print(f"resuming {out} from step {state['step']} ({path.name})")
        rundir.truncate_metrics(counters["vstep"] * n)
    logger = MetricsLogger(
        rundir.metrics, rundir.tensorboard, purge_step=counters["vstep"] * n if resume else None
    )
    if resume and feedback is not None:
        # Answer the queries left pending; refit if the store got ahead of the checkpoint.
        caught_up = feedback.catch_up()
        if caught_up:
            logger.log(counters["vstep"] * n, caught_up)
        if schedule.actor_objective == "preference":
            labeled = labeled_states(store.labeled_pairs())
    obs, _ = envs.reset(seed=cfg.seed + counters["vstep"])
    act_space.seed(cfg.seed + counters["vstep"])
    states = vec_sim_states(envs)
    episode_step = np.zeros(n, dtype=np.int64)
    episode_return = np.zeros(n)
    sac_metrics: dict[str, jax.Array] = {}
    policy_act: np.ndarray | None = None  # the actions the learner drew for ``obs``
    total_vsteps = math.ceil(cfg.steps / n)
    # PEBBLE's pre-training: from --learning-starts, this many steps on the state entropy.
    pretrain_end = cfg.learning_starts + schedule.pretrain_steps if schedule.pretrain_steps else 0
    # The absorbing state's r̂ (DESIGN.md), read once per fit rather than every step.
    held = reward_model.absorbing_reward() if reward_model is not None else 0.0
    tick, tick_step = time.monotonic(), counters["vstep"] * n
    step = counters["vstep"] * n

    with stop, progress_bar(cfg.progress, total_vsteps * n, console) as progress:
        task = progress.task_ids[0]
        for vstep in range(counters["vstep"], total_vsteps):
            step = vstep * n

            # ---- PEBBLE: pre-training ends; critics of the intrinsic reward are dropped ----
            if pretrain_end and step >= pretrain_end and not counters.get("pretrained"):
                sac.reset_critics()
                counters["pretrained"] = 1

            # ---- Act in the envs: the true reward goes aside, never to the learner ----
            if step < cfg.learning_starts:
                act = np.stack([act_space.sample() for _ in range(n)])
            else:
                act = sac.act(obs) if policy_act is None else policy_act
            next_obs, true_reward, terminated, truncated, info = envs.step(act)
            done = terminated | truncated
            real_next_obs = next_obs.copy()
            if done.any():
                real_next_obs[done] = np.stack(info["final_obs"][done])
            # The true reward pays nothing after a fall; always an array: one compilation.
            absorbing_reward = np.zeros(n, np.float32)
            if reward_model is None:
                reward = true_reward.astype(np.float32)
            else:
                reward = reward_model.reward(obs, act)
                if cfg.absorbing_states:
                    absorbing_reward[terminated] = held
            buffer.add(obs, act, true_reward, terminated, real_next_obs, states, episode_step)
            # ---- SAC: store the step, one gradient step per env step on r̂, next actions:
            # ---- one jitted call (the learner's buffer stays on the device) ----
            updates = n if step + n >= cfg.learning_starts else 0
            buffer.learner, policy_act, metrics = sac.add_update_act(
                buffer.learner,
                obs,
                act,
                reward,
                terminated,
                real_next_obs,
                next_obs,
                updates,
                labeled,
                absorbing_reward,
                intrinsic=(step < pretrain_end) if pretrain_end else None,
            )
            # The last call that moved the actor (with a policy delay, some calls move only
            # the critics).
            if updates and float(metrics["actor_updates"]) > 0:
                sac_metrics = metrics
            episode_return += true_reward
            for i in np.flatnonzero(done):
                recent_returns.append(float(episode_return[i]))
            episode_return[done] = 0.0
            episode_step = np.where(done, 0, episode_step + 1)
            obs = next_obs
            states = vec_sim_states(envs)
            step += n

            # ---- Feedback round: queries -> who answers -> store -> discriminator (eq. 1)
            # ---- -> reward model (eqs. 5-6) -> relabel the replay buffer with r̂ ----
            if feedback is not None and feedback.due(step):
                progress.update(task, phase="feedback round")
                logger.log(step, feedback.run_round())
                held = reward_model.absorbing_reward() if reward_model is not None else 0.0
                if schedule.actor_objective == "preference":
                    labeled = labeled_states(store.labeled_pairs())
                progress.update(task, labels=feedback.labels_used, phase="")

            # ---- Evaluate the deterministic policy on the true reward ----
            if step >= counters["next_eval"] or vstep == total_vsteps - 1:
                progress.update(task, phase="eval")
                ev = evaluate(sac, eval_env, cfg.eval_episodes, seed=10_000 + step)
                logger.log(step, ev)
                last_eval = ev[EVAL_MEAN]
                if cfg.progress and not console.is_terminal:
                    # No live bar in a log file: one plain line per evaluation instead.
                    console.print(
                        f"step {step}/{total_vsteps * n}: eval return {last_eval:.1f}, "
                        f"labels {feedback.labels_used if feedback else 0}, "
                        f"{time.monotonic() - started:.0f} s"
                    )
                counters["next_eval"] += cfg.eval_every
                progress.update(task, phase="")

            if step >= counters["next_log"]:
                now = time.monotonic()
                sps = (step - tick_step) / max(now - tick, 1e-9)
                tick, tick_step = now, step
                row: dict[str, float | int | bool] = {STEPS_PER_SECOND: sps}
                if recent_returns:
                    row[TRUE_RETURN_MEAN] = float(np.mean(recent_returns[-20:]))
                row |= {f"sac/{k}": float(v) for k, v in sac_metrics.items()}
                check_finite(row, step)
                logger.log(step, row)
                if page is not None:
                    rundir.write_status(phase="training", env_step=step, steps=cfg.steps)
                counters["next_log"] += cfg.log_every
                progress.update(task, sps=sps)
            if vstep % 16 == 0 or vstep == total_vsteps - 1:  # the bar costs ~20 µs a call
                progress.update(task, completed=step, ret=f"{last_eval:.0f}")

            # ---- Checkpoint: every --checkpoint-every steps, and on Ctrl-C ----
            counters["vstep"] = vstep + 1
            if step >= counters["next_checkpoint"] or stop.requested:
                progress.update(task, phase="checkpoint")
                checkpoint.save(training_state(), ckpt_dir)
                counters["next_checkpoint"] += cfg.checkpoint_every
                progress.update(task, phase="")
            if stop.requested:
                raise KeyboardInterrupt

    # ---- Save the policy and write the report ----
    checkpoint.save(training_state(), ckpt_dir)
    # final.ckpt: the policy alone, for `gapref eval` (latest.ckpt holds everything else).
    checkpoint.write(policy_state() | {"step": step}, ckpt_dir / checkpoint.FINAL)
    counts = store.label_counts()
    human_seconds = store.human_seconds()
    if page is not None:
        rundir.write_status(phase="finished", env_step=step, steps=cfg.steps, needed=0)
        from gapref.web.app import stop as stop_page

        stop_page(*page)  # before the store closes: no answer in flight meets a closed store
    store.close()
    wall = time.monotonic() - started
    logger.log(step, {DONE: True, WALL_SECONDS: wall})
    logger.close()
    envs.close()
    eval_env.close()
    return RunSummary(
        run_dir=out,
        final_return=last_eval,
        labels={k: v for k, v in counts.items() if v},
        human_seconds=human_seconds,
        wall_seconds=wall,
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
