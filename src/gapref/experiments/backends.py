"""Where a grid's cells run: :func:`run_cell` brings one cell to done (skip, continue or
train), and a backend runs it on cells, ``slots`` at a time: worker processes on this machine
(:class:`LocalBackend`, pinned to a core each, stopping with the grid) or Ray tasks
(:class:`RayBackend`)."""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, Protocol

from rich.console import Console

from gapref.config import ConfigError, TrainConfig, resume_config, run_dir
from gapref.jaxsetup import configure_jax
from gapref.metrics import DONE
from gapref.rundir import RunDir

CellState = Literal["done", "partial", "new"]


def cell_state(cell: TrainConfig) -> CellState:
    """done: the run logged its final row; partial: it started and did not; new: not started."""
    return run_state(run_dir(cell))


def run_state(folder: Path) -> CellState:
    """:func:`cell_state` of the run in ``folder``."""
    out = RunDir(folder)
    row = out.last_metrics_row()
    if row is not None and row.get(DONE) is True:
        return "done"
    # train.run writes config.json before anything can be logged or checkpointed.
    return "partial" if out.config.is_file() else "new"


def run_cell(cell: TrainConfig) -> str:
    """Bring one cell to done: skip it, continue it or train it; says which.

    A top-level function, so that worker processes and Ray can pickle it. The run's console
    output goes to its ``console.log``, not into the grid's display.
    """
    configure_jax(cell.threads)  # before JAX is imported in this worker
    from gapref.train import run  # JAX and MuJoCo only in the workers

    state = cell_state(cell)
    if state == "done":
        return "skipped (done)"
    out = run_dir(cell)
    out.mkdir(parents=True, exist_ok=True)
    with RunDir(out).console_log.open("a", encoding="utf-8") as log:
        console = Console(file=log, width=100)
        try:
            if state == "partial":
                run(resume_config(out), console=console, resume=True)
                _report(RunDir(out), cell.env, console)
                return "resumed and finished"
            run(cell, console=console)
            _report(RunDir(out), cell.env, console)
            return "trained"
        except KeyboardInterrupt:
            if _GRID_PARENT is not None and os.getppid() != _GRID_PARENT:
                log.flush()
                os._exit(130)  # the checkpoint is written; there is no grid left to tell
            raise


def _report(run: RunDir, env_id: str, console: Console) -> None:
    """A finished cell's report, as ``gapref train`` writes one: its policy's clip and strip
    where they can be drawn, then report.md. A failure is a note in the cell's console.log:
    the cell is done either way (its metrics say so), and ``gapref plot CELL`` tries again."""
    from gapref.experiments.report import write_report
    from gapref.render import policy_pictures

    try:
        if note := policy_pictures(run, env_id):
            console.print(f"note: {note}")
        console.print(f"report: {write_report(run.path)}")
    except Exception as err:  # noqa: BLE001  # the cell trained: a picture must not fail it
        console.print(f"note: no report for this cell ({err}); gapref plot {run.path} retries.")


class Backend(Protocol):
    """Runs :func:`run_cell` on cells, ``slots`` at a time."""

    slots: int

    def submit(self, cell: TrainConfig) -> Any: ...

    def wait(self, handles: Sequence[Any], timeout: float) -> list[Any]:
        """The handles among ``handles`` that finished, waiting at most ``timeout`` s."""
        ...

    def result(self, handle: Any) -> str: ...

    def close(self) -> None: ...


#: The grid's process, in a local worker (None elsewhere), and how long a worker whose grid
#: died may take to write its checkpoint before it exits regardless.
_GRID_PARENT: int | None = None
_ORPHAN_GRACE_SECONDS = 300.0


def _init_worker(parent: int, slot: Any, slots: int) -> None:
    """A local worker's initializer: pin it to a core of its own, and stop with the grid."""
    _pin_to_a_core(slot, slots)
    _stop_with_parent(parent)


def _pin_to_a_core(slot: Any, slots: int) -> None:
    """With no more workers than cores, give each worker one core of its own.

    XLA's CPU runtime keeps helper threads busy beside the main one even on one "thread", so
    unpinned workers crowd each other: two pinned Hopper workers ran 64 env steps/s each
    against 57 unpinned (2x256 nets, 2 cores).
    """
    cores = sorted(os.sched_getaffinity(0))
    if slots > len(cores):
        return
    with slot.get_lock():
        index = slot.value
        slot.value += 1
    os.sched_setaffinity(0, {cores[index % len(cores)]})


def _stop_with_parent(parent: int) -> None:
    """When the grid's process dies, stop as Ctrl-C would.

    Without it, a grid killed with ``kill`` or ``kill -9`` leaves its workers training, and a
    restarted grid would find them still writing in the cells it resumes. The worker gets
    SIGINT instead, so its run writes a checkpoint and exits.
    """

    global _GRID_PARENT
    _GRID_PARENT = parent

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(_ORPHAN_GRACE_SECONDS)  # a checkpoint is written in seconds
        os._exit(130)

    threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()


class LocalBackend:
    """Worker processes on this machine (spawned: no forked JAX or MuJoCo state)."""

    def __init__(self, workers: int | None, address: str | None = None) -> None:
        self.slots = workers or os.cpu_count() or 1
        context = multiprocessing.get_context("spawn")
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=self.slots,
            mp_context=context,
            initializer=_init_worker,
            initargs=(os.getpid(), context.Value("i", 0), self.slots),
        )

    def submit(self, cell: TrainConfig) -> concurrent.futures.Future[str]:
        return self._pool.submit(run_cell, cell)

    def wait(self, handles: Sequence[Any], timeout: float) -> list[Any]:
        done, _ = concurrent.futures.wait(
            handles, timeout=timeout, return_when=concurrent.futures.FIRST_COMPLETED
        )
        return list(done)

    def result(self, handle: Any) -> str:
        return handle.result()

    def close(self) -> None:
        # On Ctrl-C the workers got the signal too: wait while they write their checkpoints.
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    """Ray tasks, on a cluster (``--address``) or on a Ray started here."""

    def __init__(self, workers: int | None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("the Ray backend needs Ray: pip install 'gapref[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            if address is not None:
                ray.init(address=address)
            else:
                ray.init()
        self.slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._run_cell = ray.remote(run_cell)

    def submit(self, cell: TrainConfig) -> Any:
        return self._run_cell.remote(cell)

    def wait(self, handles: Sequence[Any], timeout: float) -> list[Any]:
        ready, _ = self._ray.wait(list(handles), num_returns=1, timeout=timeout)
        return list(ready)

    def result(self, handle: Any) -> str:
        return self._ray.get(handle)

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()


BACKENDS: dict[str, type[LocalBackend] | type[RayBackend]] = {
    "local": LocalBackend,
    "ray": RayBackend,
}
