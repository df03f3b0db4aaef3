"""``reproduce(config)``: train the grid behind the paper's Table 1, then tabulate and plot it.

The grid is envs x methods x seeds cells, each an ordinary run directory
``<out>/<env>/<method>/s<seed>/``. Cells run in worker processes (or Ray tasks); a finished
cell is skipped on a restart and a killed one continues from its newest checkpoint, so the
same command can be run again until the grid is complete.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import signal
import threading
import time
import types
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol, Union, get_args, get_origin, get_type_hints

import tyro
from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from gapref.config import (
    ConfigError,
    TrainConfig,
    resume_config,
    run_dir,
    to_json,
)
from gapref.experiments.aggregate import find_cells, write_outputs
from gapref.learn import configure_jax
from gapref.metrics import DONE
from gapref.rundir import RunDir, read_config
from gapref.validate import validate_train


@dataclass(frozen=True)
class ReproduceConfig:
    """Train the grid of the paper's Table 1 (envs x methods x seeds), then tabulate and plot it."""

    envs: str = "Swimmer-v5,Hopper-v5,HalfCheetah-v5,Ant-v5"
    """Gymnasium MuJoCo env ids, comma-separated (the table's columns)."""
    methods: str = "real-reward,synthetic-175,human-175,human-345,gan-50,gan-175"
    """Methods, comma-separated (the table's rows); see gapref train --help for the list."""
    seeds: int = 3
    """Seeds per (env, method): 0, 1, ... seeds-1."""
    steps: int = 300_000
    """Env steps each cell trains for."""
    out: Path = Path("results/table1")
    """Grid directory: cells go to OUT/<env>/<method>/s<seed>, the table and plots to OUT."""
    backend: Literal["local", "ray"] = "local"
    """Where cells run: local (worker processes on this machine) or ray (tasks on a cluster)."""
    workers: int | None = None
    """Cells run at once (default: local, this machine's CPU count; ray, the cluster's CPUs)."""
    address: str | None = None
    """Address of the Ray cluster to join (default: start a local Ray)."""
    extra: tuple[str, ...] = ()
    """gapref train settings for every cell, as flag=value (e.g. eval_every=5000 num_envs=1)."""


@dataclass(frozen=True)
class PlotConfig:
    """Tabulate and plot a grid of runs again (table.md, summary.json, PNGs), without training."""

    grid: Annotated[Path, tyro.conf.Positional]
    """Grid directory written by gapref reproduce (cells under GRID/<env>/<method>/s<seed>)."""


# --------------------------------------------------------------------------------------
# The cells
# --------------------------------------------------------------------------------------

#: TrainConfig fields the grid sets itself; an --extra override of them would break the layout.
_GRID_FIELDS = {
    "env": "--envs",
    "method": "--methods",
    "seed": "--seeds",
    "out": "--out",
    "resume": "a restart of gapref reproduce (finished cells are skipped, others continue)",
}
#: Fields that may differ between a cell's saved config and a restart's.
_NOT_COMPARED = ("out", "resume", "progress")


def _split(flag: str, text: str) -> list[str]:
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        raise ConfigError(f"{flag} {text!r} names nothing; give comma-separated names.")
    return names


def _convert(item: str, name: str, text: str, hint: Any) -> object:
    """``text`` as a value of the TrainConfig field ``name`` (annotated ``hint``)."""
    if get_origin(hint) in (Union, types.UnionType) and type(None) in get_args(hint):
        if text.lower() in ("none", "null"):
            return None
        (hint,) = [arg for arg in get_args(hint) if arg is not type(None)]
    if hint is bool:
        kind = "true or false"
        if text.lower() in ("true", "1", "yes", "false", "0", "no"):
            return text.lower() in ("true", "1", "yes")
    elif get_origin(hint) is tuple:
        kind = "comma-separated integers, e.g. 64,64"
        parts = text.replace(",", " ").split()
        if parts and all(part.isdigit() for part in parts):
            return tuple(int(part) for part in parts)
    else:
        kind = f"a value of type {getattr(hint, '__name__', hint)}"
        try:
            return hint(text)
        except (TypeError, ValueError):
            pass
    raise ConfigError(f"--extra {item!r} is not accepted; {name} takes {kind}.")


def parse_extra(extra: Sequence[str]) -> dict[str, object]:
    """``flag=value`` overrides as TrainConfig field values; ConfigError (one sentence) if bad."""
    hints = get_type_hints(TrainConfig)
    values: dict[str, object] = {}
    for item in extra:
        flag, sep, text = item.partition("=")
        name = flag.strip().lstrip("-").replace("-", "_")
        if not sep or not name:
            raise ConfigError(
                f"--extra {item!r} is not accepted; write flag=value, e.g. eval_every=5000."
            )
        if name not in hints:
            raise ConfigError(
                f"--extra {item!r} is not accepted; {name!r} is not a setting of gapref train "
                f"(see gapref train --help, e.g. eval_every)."
            )
        if name in _GRID_FIELDS:
            raise ConfigError(
                f"--extra {item!r} is not accepted; the grid sets {name} itself "
                f"(use {_GRID_FIELDS[name]})."
            )
        values[name] = _convert(item, name, text.strip(), hints[name])
    return values


def _check_saved(cell: TrainConfig, compared: set[str]) -> None:
    """ConfigError if the cell's directory holds a run whose settings differ from the cell's
    in one of ``compared``: the fields the grid's command sets (env, method, seed, steps and
    every --extra). A field left at its default is not compared: a partial cell resumes
    with its saved config, so a default changed by a newer gapref cannot alter it."""
    saved_path = RunDir(run_dir(cell)).config
    if not saved_path.is_file():
        return
    try:
        saved = read_config(saved_path)
    except (OSError, ValueError) as err:
        raise ConfigError(f"{saved_path} is unreadable ({err}); move that cell away.") from None
    wanted = to_json(cell)
    for key, value in wanted.items():
        if key in compared and key not in _NOT_COMPARED and key in saved and saved[key] != value:
            raise ConfigError(
                f"{run_dir(cell)} holds a run with {key}={saved[key]!r}, not {value!r}; "
                f"restart with the grid's old settings, or choose another --out."
            )


def cells(cfg: ReproduceConfig) -> list[TrainConfig]:
    """The grid's runs, env-major, each validated; ConfigError (one sentence) for a bad value."""
    if cfg.seeds <= 0:
        raise ConfigError(f"--seeds {cfg.seeds} is not accepted; it must be a positive integer.")
    if cfg.steps <= 0:
        raise ConfigError(f"--steps {cfg.steps} is not accepted; it must be a positive integer.")
    if cfg.workers is not None and cfg.workers <= 0:
        raise ConfigError(
            f"--workers {cfg.workers} is not accepted; it must be a positive integer."
        )
    if cfg.backend not in BACKENDS:
        raise ConfigError(f"--backend {cfg.backend!r} is unknown; accepted: local, ray.")
    overrides: dict[str, object] = {"steps": cfg.steps, "progress": False, "threads": 1}
    extra = parse_extra(cfg.extra)
    overrides |= extra
    compared = {"env", "method", "seed", "steps", *extra}
    grid: list[TrainConfig] = []
    for env in _split("--envs", cfg.envs):
        for method in _split("--methods", cfg.methods):
            for seed in range(cfg.seeds):
                out = cfg.out / env / method / f"s{seed}"
                cell = TrainConfig(env=env, method=method, seed=seed, out=out, **overrides)  # type: ignore[arg-type]
                # A restart finds cells that hold runs: those are continued, not rejected.
                validate_train(cell, resuming=True)
                _check_saved(cell, compared)
                grid.append(cell)
    return grid


def cell_name(cell: TrainConfig) -> str:
    return f"{cell.env}/{cell.method}/s{cell.seed}"


CellState = Literal["done", "partial", "new"]


def cell_state(cell: TrainConfig) -> CellState:
    """done: the run logged its final row; partial: it started and did not; new: not started."""
    out = RunDir(run_dir(cell))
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
                return "resumed and finished"
            run(cell, console=console)
            return "trained"
        except KeyboardInterrupt:
            if _GRID_PARENT is not None and os.getppid() != _GRID_PARENT:
                log.flush()
                os._exit(130)  # the checkpoint is written; there is no grid left to tell
            raise


# --------------------------------------------------------------------------------------
# Where cells run
# --------------------------------------------------------------------------------------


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

    def __init__(self, cfg: ReproduceConfig) -> None:
        self.slots = cfg.workers or os.cpu_count() or 1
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

    def __init__(self, cfg: ReproduceConfig) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("the Ray backend needs Ray: pip install 'gapref[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            if cfg.address is not None:
                ray.init(address=cfg.address)
            else:
                ray.init()
        self.slots = cfg.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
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


class CellsFailed(RuntimeError):
    """Some cells raised; the table and plots were written from the others."""

    def __init__(self, message: str, outputs: list[Path]) -> None:
        super().__init__(message)
        self.outputs = outputs


# --------------------------------------------------------------------------------------
# The grid
# --------------------------------------------------------------------------------------


def _view(total: int, done: int, running: Sequence[TrainConfig], failed: int) -> Group:
    """The live display: cells done / running / left, and each running cell's env step."""
    left = total - done - len(running) - failed
    header = Table.grid(padding=(0, 1))
    header.add_row(
        Text("cells", style="bold"),
        ProgressBar(total=max(total, 1), completed=done + failed, width=30),
        Text(
            f"{done} done, {len(running)} running, {left} left"
            + (f", {failed} failed" if failed else "")
        ),
    )
    table = Table(box=None, show_header=bool(running), padding=(0, 2))
    table.add_column("running cell")
    table.add_column("env step", justify="right")
    for cell in running:
        row = RunDir(run_dir(cell)).last_metrics_row()
        step = int(row["step"]) if row is not None and "step" in row else 0
        table.add_row(cell_name(cell), f"{step:,} / {cell.steps:,}")
    return Group(header, table)


def reproduce(cfg: ReproduceConfig, console: Console | None = None) -> list[Path]:
    """Bring every cell of the grid to done, then write the table and plots into ``cfg.out``.

    Returns:
        The paths :func:`write_outputs` wrote.

    Raises:
        ConfigError: for a bad value in ``cfg`` (before anything runs).
        CellsFailed: if a cell raised; the outputs are written from the others first.
    """
    console = console or Console(stderr=True)
    grid = cells(cfg)
    backend = BACKENDS[cfg.backend](cfg)
    console.print(f"grid {cfg.out}: {len(grid)} cells, {backend.slots} at a time ({cfg.backend})")
    done = 0
    todo: deque[TrainConfig] = deque()
    for cell in grid:
        if cell_state(cell) == "done":
            console.print(f"{cell_name(cell)}: skipped (done)")
            done += 1
        else:
            todo.append(cell)
    failures: list[tuple[TrainConfig, BaseException]] = []
    in_flight: dict[Any, TrainConfig] = {}
    started = time.monotonic()
    try:
        with Live(_view(len(grid), done, [], 0), console=console, refresh_per_second=2) as live:
            while todo or in_flight:
                while todo and len(in_flight) < backend.slots:
                    cell = todo.popleft()
                    in_flight[backend.submit(cell)] = cell
                for handle in backend.wait(list(in_flight), timeout=1.0):
                    cell = in_flight.pop(handle)
                    try:
                        outcome = backend.result(handle)
                    except Exception as err:  # one bad cell must not stop the grid
                        failures.append((cell, err))
                        live.console.print(f"[red]{cell_name(cell)}: failed: {err}")
                    else:
                        done += 1
                        live.console.print(f"{cell_name(cell)}: {outcome}")
                live.update(_view(len(grid), done, list(in_flight.values()), len(failures)))
    finally:
        backend.close()
    if not console.is_terminal:
        console.line()  # Live leaves its last frame without a newline where nothing redraws
    console.print(f"grid ran for {time.monotonic() - started:.0f} s")
    outputs = write_outputs(cfg.out)
    console.print(f"table: {outputs[0]}")
    if failures:
        first, first_error = failures[0]
        raise CellsFailed(
            f"{len(failures)} of {len(grid)} cells failed "
            f"(first: {cell_name(first)}: {first_error}); "
            f"the table covers the others; run the same command again to retry them.",
            outputs,
        )
    return outputs


def plot(grid: Path) -> list[Path]:
    """Write a grid's table and plots again from its runs' files, without training."""
    if not Path(grid).is_dir():
        raise ConfigError(f"{grid} is not a directory; pass the --out of gapref reproduce.")
    if not find_cells(grid):
        raise ConfigError(
            f"{grid} holds no runs; expected run directories at {grid}/<env>/<method>/s<seed>."
        )
    return write_outputs(grid)
