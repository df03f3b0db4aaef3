"""The settings of the commands that need no learner: ``gapref label``, ``eval`` and
``plot`` (``export``'s live in :mod:`gapref.export`), and ``reproduce``'s grid (which
:mod:`gapref.experiments.reproduce` runs).

Importing this module loads neither JAX nor MuJoCo, so that serving the page of an existing
run, asking ``eval --help`` or tabulating a finished grid starts at once; the commands import
what they need when they run (``eval`` loads the policy, and so JAX, only then).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from gapref.teachers.web import PageConfig


@dataclass(frozen=True)
class LabelConfig:
    """Serve the labeling page for an existing run (a person answers its pending queries)."""

    run: Annotated[Path, tyro.conf.Positional]
    """Run directory of a gapref train run."""
    page: Annotated[PageConfig, tyro.conf.OmitArgPrefixes] = PageConfig()


@dataclass(frozen=True)
class EvalConfig:
    """Evaluate a saved policy on the true reward."""

    run: Annotated[Path, tyro.conf.Positional]
    """Run directory of a finished (or checkpointed) training run."""
    episodes: int = 10
    """Episodes to run with the deterministic policy."""
    seed: int = 12345
    """Seed of the evaluation episodes."""
    checkpoint: str = "final"
    """Checkpoint name under RUN/checkpoints (without .ckpt)."""
    video: Path | None = None
    """Also write an MP4 of the first episode here, to watch what was learned."""


@dataclass(frozen=True)
class PlotConfig:
    """Tabulate and plot a grid of runs again (table.md, summary.json, PNGs), or write one
    run's report again, without training."""

    grid: Annotated[Path, tyro.conf.Positional]
    """Grid directory written by gapref reproduce (cells under GRID/<env>/<method>/s<seed>),
    or one run's directory (its report.md, with the policy's clip and strip where they can
    be drawn)."""
    allow_mixed_versions: bool = False
    """Tabulate cells that ran on different gapref commits or library versions (each cell's
    versions.json) in one table, which then says so; by default such a table is refused."""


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
    allow_mixed_versions: bool = False
    """Tabulate cells that ran on different gapref commits or library versions (each cell's
    versions.json) in one table, which then says so; by default such a table is refused."""
    status: bool = False
    """Print where each cell stands (done with its final return, at step N, or not started)
    and exit: nothing trains and nothing is written. Safe beside a running grid."""
