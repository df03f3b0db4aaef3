"""``reproduce(config)``: train the grid behind the paper's Table 1, then tabulate and plot it.

The grid is envs x methods x seeds cells, each an ordinary run directory
``<out>/<env>/<method>/s<seed>/``. Cells run in worker processes (or Ray tasks); a finished
cell is skipped on a restart and a killed one continues from its newest checkpoint, so the
same command can be run again until the grid is complete.
"""

from __future__ import annotations

import time
import types
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Union, get_args, get_origin

from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from gapref.commands import ReproduceConfig
from gapref.config import (
    ConfigError,
    TrainConfig,
    run_dir,
    settings,
    to_json,
    train_config,
    unknown_setting,
)
from gapref.experiments.aggregate import cell_summary, write_outputs
from gapref.experiments.backends import BACKENDS, cell_state
from gapref.rundir import RunDir, env_dir_name, read_config
from gapref.validate import validate_train
from gapref.versions import source_commit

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
    table = settings()
    values: dict[str, object] = {}
    for item in extra:
        flag, sep, text = item.partition("=")
        name = flag.strip().lstrip("-").replace("-", "_")
        if not sep or not name:
            raise ConfigError(
                f"--extra {item!r} is not accepted; write flag=value, e.g. eval_every=5000."
            )
        if name not in table:
            raise ConfigError(f"--extra {item!r} is not accepted; {unknown_setting(name)}.")
        if name in _GRID_FIELDS:
            raise ConfigError(
                f"--extra {item!r} is not accepted; the grid sets {name} itself "
                f"(use {_GRID_FIELDS[name]})."
            )
        values[name] = _convert(item, name, text.strip(), table[name].hint)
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
                out = cfg.out / env_dir_name(env) / method / f"s{seed}"
                cell = train_config(env=env, method=method, seed=seed, out=out, **overrides)
                # A restart finds cells that hold runs: those are continued, not rejected.
                validate_train(cell, resuming=True)
                _check_saved(cell, compared)
                grid.append(cell)
    return grid


def skip_note(cell: TrainConfig, code: str | None) -> str:
    """What a restart says of a finished cell: ``skipped (done)``, and where the cell ran on
    other gapref code than ``code`` (:func:`gapref.versions.source_commit`), both commits. A
    finished cell is never rerun, so a grid restarted after a fix would otherwise mix cells
    of the old code into the new table without a word."""
    ran_on = RunDir(run_dir(cell)).read_versions().get("gapref_commit")
    if not ran_on or not code or ran_on == code:
        return "skipped (done)"
    return (
        f"skipped (done, on gapref {_short(ran_on)}, not this {_short(code)}; "
        "move the cell's folder away to run it again)"
    )


def _short(commit: str) -> str:
    head, plus, changes = commit.partition("+")
    return head[:7] + plus + changes


def cell_name(cell: TrainConfig) -> str:
    return f"{cell.env}/{cell.method}/s{cell.seed}"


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


def status(cfg: ReproduceConfig, console: Console | None = None) -> dict[str, int]:
    """Print the grid's cells as they stand, reading only their files; the count of each state.

    Raises:
        ConfigError: for a bad value in ``cfg``, as :func:`reproduce` would.
    """
    console = console or Console()
    title = f"grid {cfg.out}, {cfg.steps:,} env steps a cell"
    table = Table(title=title, title_justify="left", padding=(0, 1))
    table.add_column("cell", no_wrap=True)
    table.add_column("state", no_wrap=True)
    for column in ("env step", "return (last 3 evals)", "wall hours"):
        table.add_column(column, justify="right")
    counts = {"done": 0, "partial": 0, "new": 0}
    for cell in cells(cfg):
        state = cell_state(cell)
        counts[state] += 1
        try:
            summary = cell_summary(run_dir(cell)) if state != "new" else None
        except (OSError, ValueError):  # started, nothing logged yet
            summary = None
        step = summary["steps_reached"] if summary else 0
        final = summary["final_return"] if summary else None
        table.add_row(
            cell_name(cell),
            {"done": "done", "partial": "started", "new": "not started"}[state],
            f"{step:,}",
            "—" if final is None else f"{final:.1f}",
            f"{summary['wall_hours']:.2f}" if summary else "—",
        )
    console.print(table)
    console.print(
        f"{counts['done']} done, {counts['partial']} started, {counts['new']} not started; "
        "the same command without --status trains what is left."
    )
    return counts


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
    backend = BACKENDS[cfg.backend](cfg.workers, cfg.address)
    console.print(f"grid {cfg.out}: {len(grid)} cells, {backend.slots} at a time ({cfg.backend})")
    done = 0
    todo: deque[TrainConfig] = deque()
    code = source_commit()
    for cell in grid:
        if cell_state(cell) == "done":
            console.print(f"{cell_name(cell)}: {skip_note(cell, code)}")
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
    outputs = write_outputs(cfg.out, allow_mixed_versions=cfg.allow_mixed_versions)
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
