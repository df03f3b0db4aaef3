"""The same seed on the same code gives the same run, bit for bit: the simulated person's
queries and mistakes, every logged number, the learned networks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gapref.checkpoint import load
from gapref.cli import main
from gapref.data.store import PreferenceStore

pytestmark = pytest.mark.xdist_group("determinism")

# human-100's person (simulated, 10% mistakes) and reward learning, shrunk: two rounds, a
# reward fit and a relabel each, gradient steps of the actor-critic between them.
RUN = [
    "--env",
    "Hopper-v5",
    "--method",
    "human-100",
    "--steps",
    "900",
    "--num-envs",
    "1",
    "--learning-starts",
    "300",
    "--labels-initial",
    "30",
    "--labels-per-round",
    "10",
    "--feedback-every",
    "300",
    "--segment-length",
    "15",
    "--eval-every",
    "900",
    "--eval-episodes",
    "1",
    "--log-every",
    "300",
    "--nets",
    "tiny",
    "--no-progress",
]

#: Metric keys that measure the machine, not the run.
WALL_CLOCK = ("time", "steps_per_second", "seconds_per", "_wall", "wall_")


def _run(out: Path, seed: int) -> None:
    assert main(["train", *RUN, "--seed", str(seed), "--out", str(out)]) == 0


def _labels(run: Path) -> list[tuple[object, ...]]:
    with PreferenceStore(run / "prefs.sqlite", readonly=True) as store:
        history = store.label_history()
        pairs = store.labeled_pairs()
        truth = store.true_return_differences([int(q) for q in pairs.query_ids])
    rows = [(h["query_id"], h["seg1"], h["seg2"], h["p"], h["source"]) for h in history]
    return rows + [("segments", pairs.obs1.tobytes(), pairs.obs2.tobytes(), truth.tobytes())]


def _metrics(run: Path) -> list[dict[str, object]]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return [
        {k: v for k, v in row.items() if not any(mark in k for mark in WALL_CLOCK)} for row in rows
    ]


def _mistakes(run: Path) -> int:
    """Labels that order their pair against the true return."""
    with PreferenceStore(run / "prefs.sqlite", readonly=True) as store:
        pairs = store.labeled_pairs(["simulated_human"])
        truth = store.true_return_differences([int(q) for q in pairs.query_ids])
    decided = (pairs.p != 0.5) & (truth != 0)
    return int(((pairs.p[decided] > 0.5) != (truth[decided] > 0)).sum())


def _params(run: Path) -> list[np.ndarray]:
    import jax

    state, _ = load(run / "checkpoints")
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(state["sac"])]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("determinism")
    _run(root / "a", 4)
    _run(root / "b", 4)
    return root / "a", root / "b"


def test_the_simulated_persons_queries_and_mistakes_repeat_bit_for_bit(
    runs: tuple[Path, Path],
) -> None:
    first, second = runs
    assert _mistakes(first) > 0  # the person erred: the test covers the mistakes' draws
    assert len(_labels(first)) > 30  # both rounds' labels, and the segments they compare
    assert _labels(first) == _labels(second)


def test_every_logged_number_and_the_networks_repeat_bit_for_bit(
    runs: tuple[Path, Path],
) -> None:
    first, second = runs
    metrics = _metrics(first)
    assert any("reward/loss" in row for row in metrics) and any(
        "sac/alpha" in row for row in metrics
    )
    assert metrics == _metrics(second)
    a, b = _params(first), _params(second)
    assert len(a) > 10 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs two cores to pin to one",
)
@pytest.mark.parametrize("threads", [1, 2])
def test_a_run_keeps_to_as_many_cores_as_its_threads(threads: int) -> None:
    """XLA sizes its CPU thread pool by the cores a process may use, and the pool's size
    changes a run's rounding: a fresh process that sets JAX up for ``threads`` threads keeps
    to that many cores (all it has when it has no more), so its numbers follow --threads."""
    probe = (
        "import os; from gapref.jaxsetup import configure_jax; "
        f"configure_jax({threads}); import jax; jax.numpy.zeros(1).block_until_ready(); "
        "print(len(os.sched_getaffinity(0)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    assert int(out.strip().splitlines()[-1]) == min(threads, len(os.sched_getaffinity(0)))
