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
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from gapref import checkpoint
from gapref.build import Parts, build
from gapref.config import (
    ConfigError,
    TrainConfig,
    run_dir,
)
from gapref.evaluation import distance_travelled, evaluate
from gapref.metrics import (
    DONE,
    EVAL_MEAN,
    STEPS_PER_SECOND,
    WALL_SECONDS,
    MetricsLogger,
)
from gapref.phases import EnvStream, PreTraining, Throughput, evaluation, learner_reward, warm_start
from gapref.resume import LoopState, restore, training_state
from gapref.rl.buffers import LabeledStates
from gapref.rl.replay import label_rows, labeled_states
from gapref.rundir import RunDir

POLICY_EPISODE_SEED = 12_345
"""Seed of the final policy's episode that the report shows (gapref eval's default seed)."""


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
    stop = StopRequest()
    parts = build(cfg, console, resume, should_stop=lambda: stop.requested)
    loop = LoopState(
        counters={
            "vstep": 0,
            "next_eval": cfg.eval_every,
            "next_log": cfg.log_every,
            "next_checkpoint": cfg.checkpoint_every,
        }
    )
    if resume:
        restore(parts, loop, console)
    logger = MetricsLogger(
        parts.rundir.metrics,
        parts.rundir.tensorboard,
        purge_step=loop.counters["vstep"] * cfg.num_envs if resume else None,
    )
    if resume and parts.feedback is not None:
        # Answer the queries left pending; refit if the store got ahead of the checkpoint.
        caught_up = parts.feedback.catch_up()
        if caught_up:
            logger.log(loop.counters["vstep"] * cfg.num_envs, caught_up)
    labeled = eq8_states(parts)
    with stop:
        step = train_loop(parts, loop, logger, labeled, stop, console, started)
    return finish(parts, loop, logger, step, started)


def eq8_states(parts: Parts) -> LabeledStates | None:
    """The eq. 8 term's states with the preference objective (None with SAC's own): every
    labeled state, padded to what the label budget fills; before the first decided label,
    none in those shapes (the term off), so that the updates compile once a run."""
    cfg, feedback = parts.cfg, parts.feedback
    if cfg.sac.actor_objective != "preference" or feedback is None:
        return None
    budget = cfg.feedback.label_budget
    states = labeled_states(parts.store.labeled_pairs(), budget)
    if states is None:
        rows = label_rows(budget, feedback.segment_length)
        states = LabeledStates.none(rows, parts.buffer.obs_dim, parts.buffer.act_dim)
    return states


def train_loop(
    parts: Parts,
    loop: LoopState,
    logger: MetricsLogger,
    labeled: LabeledStates | None,
    stop: StopRequest,
    console: Console,
    started: float,
) -> int:
    """Algorithm 1 from the loop's counters to ``--steps``; the last env step reached. Each
    phase is a part of :mod:`gapref.phases` or one call of the feedback loop."""
    cfg, counters = parts.cfg, loop.counters
    sac, buffer = parts.sac, parts.buffer
    feedback, reward_model = parts.feedback, parts.reward_model
    n = cfg.num_envs
    stream = EnvStream(parts.envs, parts.act_space)
    stream.reset(cfg.seed + counters["vstep"])
    pretraining = PreTraining(cfg.learning_starts, cfg.feedback.pretrain_steps, counters)
    sac_metrics: dict[str, jax.Array] = {}
    policy_act: np.ndarray | None = None  # the actions the learner drew for ``stream.obs``
    total_vsteps = math.ceil(cfg.steps / n)
    # The absorbing state's r̂ (DESIGN.md), read once per fit rather than every step.
    held = reward_model.absorbing_reward() if reward_model is not None else 0.0
    step = counters["vstep"] * n
    throughput = Throughput(step)

    with progress_bar(cfg.progress, total_vsteps * n, console) as progress:
        task = progress.task_ids[0]
        for vstep in range(counters["vstep"], total_vsteps):
            step = vstep * n

            # ---- Act in the envs: the true reward goes aside, never to the learner ----
            if step < cfg.learning_starts:
                act = stream.random_actions()
            else:
                act = sac.act(stream.obs) if policy_act is None else policy_act
            obs, states, episode_step = stream.obs, stream.states, stream.episode_step
            t = stream.step(act)
            reward, absorbing_reward = learner_reward(parts, obs, t, step, held)
            buffer.add(obs, act, t.true_reward, t.terminated, t.real_next_obs, states, episode_step)
            # ---- SAC: store the step, one gradient step per env step on r̂, next actions:
            # ---- one jitted call (the learner's buffer stays on the device) ----
            updates = n if step + n >= cfg.learning_starts else 0
            buffer.learner, policy_act, metrics = sac.add_update_act(
                buffer.learner,
                obs,
                act,
                reward,
                t.terminated,
                t.real_next_obs,
                t.next_obs,
                updates,
                labeled,
                absorbing_reward,
                intrinsic=pretraining.intrinsic(step),
            )
            # The last call that moved the actor (with a policy delay, some calls move only
            # the critics). Reading the count costs no extra wait: the actions this call
            # returned are read back to step the envs anyway.
            if updates and float(metrics["actor_updates"]) > 0:
                sac_metrics = metrics
            loop.recent_returns += stream.advance(t)
            step += n

            # ---- PEBBLE's pre-training ends: with RIME's warm start r̂ learns the intrinsic
            # ---- reward and the critics that learned its value stay; without, they go ----
            if pretraining.ends(step):
                if reward_model is not None and cfg.reward.warm_start:
                    progress.update(task, phase="warm start")
                    warm_start(parts, logger, step)
                    progress.update(task, phase="")
                else:
                    sac.reset_critics()

            # ---- Feedback round: queries -> who answers -> store -> discriminator (eq. 1)
            # ---- -> reward model (eqs. 5-6) -> relabel the replay buffer with r̂ ----
            if feedback is not None and feedback.due(step):
                progress.update(task, phase="feedback round")
                logger.log(step, feedback.run_round())
                held = reward_model.absorbing_reward() if reward_model is not None else 0.0
                labeled = eq8_states(parts)
                progress.update(task, labels=feedback.labels_used, phase="")

            # ---- Evaluate the deterministic policy on the true reward ----
            if step >= counters["next_eval"] or vstep == total_vsteps - 1:
                progress.update(task, phase="eval")
                ev = evaluation(parts, step)
                logger.log(step, ev)
                loop.last_eval = ev[EVAL_MEAN]
                if cfg.progress and not console.is_terminal:
                    # No live bar in a log file: one plain line per evaluation instead.
                    console.print(
                        f"step {step}/{total_vsteps * n}: eval return {loop.last_eval:.1f}, "
                        f"labels {feedback.labels_used if feedback else 0}, "
                        f"{time.monotonic() - started:.0f} s"
                    )
                counters["next_eval"] += cfg.eval_every
                progress.update(task, phase="")

            if step >= counters["next_log"]:
                row = throughput.row(step, loop.recent_returns, sac_metrics)
                logger.log(step, row)
                if parts.page is not None:
                    parts.rundir.write_status(phase="training", env_step=step, steps=cfg.steps)
                counters["next_log"] += cfg.log_every
                progress.update(task, sps=row[STEPS_PER_SECOND])
            if vstep % 16 == 0 or vstep == total_vsteps - 1:  # the bar costs ~20 µs a call
                progress.update(task, completed=step, ret=f"{loop.last_eval:.0f}")

            # ---- Checkpoint: every --checkpoint-every steps, and on Ctrl-C ----
            counters["vstep"] = vstep + 1
            if step >= counters["next_checkpoint"] or stop.requested:
                progress.update(task, phase="checkpoint")
                checkpoint.save(training_state(parts, loop), parts.rundir.checkpoints)
                counters["next_checkpoint"] += cfg.checkpoint_every
                progress.update(task, phase="")
            if stop.requested:
                raise KeyboardInterrupt

    return step


def finish(
    parts: Parts, loop: LoopState, logger: MetricsLogger, step: int, started: float
) -> RunSummary:
    """Save the policy, stop the labeling page, close everything; the run's summary."""
    checkpoint.save(training_state(parts, loop), parts.rundir.checkpoints)
    # final.ckpt: the policy alone, for `gapref eval` (latest.ckpt holds everything else).
    checkpoint.write(parts.policy_state() | {"step": step}, parts.rundir.final_checkpoint)
    # One episode of the final policy, saved for the report's clip (rendered by the CLI).
    states: list[np.ndarray] = []
    evaluate(parts.sac, parts.eval_env, 1, seed=POLICY_EPISODE_SEED, record=states)
    travelled: dict[str, float] = {}
    if states:
        parts.rundir.write_policy_states(np.stack(states))
        travelled = distance_travelled(parts.cfg.env, parts.eval_env, np.stack(states))
    store = parts.store
    counts = store.label_counts()
    human_seconds = store.human_seconds()
    if parts.feedback is not None:
        parts.feedback.close()  # the last round's clips, for a person who labels on later
    if parts.page is not None:
        parts.rundir.write_status(phase="finished", env_step=step, steps=parts.cfg.steps, needed=0)
        from gapref.web.app import stop as stop_page

        stop_page(*parts.page)  # before the store closes: no answer meets a closed store
    store.close()
    wall = time.monotonic() - started
    logger.log(step, {DONE: True, WALL_SECONDS: wall} | travelled)
    logger.close()
    parts.envs.close()
    parts.eval_env.close()
    return RunSummary(
        run_dir=parts.rundir.path,
        final_return=loop.last_eval,
        labels={k: v for k, v in counts.items() if v},
        human_seconds=human_seconds,
        wall_seconds=wall,
    )
