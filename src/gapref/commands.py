"""The settings of the commands that need no learner: ``gapref label``, ``eval`` and
``plot`` (``export``'s live in :mod:`gapref.export`).

Importing this module loads neither JAX nor MuJoCo, so that serving the page of an existing
run, asking ``eval --help`` or tabulating a finished grid starts at once; the commands import
what they need when they run (``eval`` loads the policy, and so JAX, only then).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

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
