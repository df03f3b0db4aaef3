"""Set a process up for JAX on CPU before anything compiles: XLA's threads, the cores the
process keeps to, the compile cache.

The learning itself lives in two packages, one for each kind of learning: :mod:`gapref.rl`
(the policy learner) and :mod:`gapref.preference` (what is learned from the person).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

_MASK_IS_CALLERS = False
"""Whether a ``configure_jax(pin=False)`` left this process's core mask to its caller."""


def configure_jax(threads: int, pin: bool = True) -> None:
    """Set up this process's JAX CPU learner: ``threads`` XLA threads and a compilation cache.

    Must run before JAX computes anything: XLA reads its flags once, when its CPU backend
    starts (the configs import JAX's modules, which start nothing). A thread count the user
    put in XLA_FLAGS is left alone. Compiled updates are kept in JAX's persistent cache
    (``$XDG_CACHE_HOME/gapref/jax``, or ``JAX_COMPILATION_CACHE_DIR`` if set): a run, a
    resumed run or a grid worker then starts in seconds instead of compiling every update
    again.

    It also keeps the process on ``threads`` cores (:func:`pin_cores`): XLA sizes its CPU
    thread pool by the cores a process may use, whatever its flags say, and that size changes
    a run's floating-point results. ``pin=False`` leaves the mask alone, in this call and every
    later one of the process (the test suite, whose workers share the machine's cores and
    call ``gapref train`` in-process).
    """
    global _MASK_IS_CALLERS
    _MASK_IS_CALLERS |= not pin
    if not _MASK_IS_CALLERS:
        pin_cores(threads)
    flags = os.environ.get("XLA_FLAGS", "")
    if "intra_op_parallelism_threads" not in flags:
        ours = (
            f"--xla_cpu_multi_thread_eigen={'true' if threads > 1 else 'false'} "
            f"intra_op_parallelism_threads={threads}"
        )
        os.environ["XLA_FLAGS"] = f"{flags} {ours}".strip()
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "gapref" / "jax"
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(cache))
    # Cache every compiled update, however quick: a run compiles a few dozen.
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    if "jax" in sys.modules:  # JAX read its environment when it was imported: tell it now
        import jax

        jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
        jax.config.update(
            "jax_persistent_cache_min_compile_time_secs",
            float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
        )


def pin_cores(threads: int) -> None:
    """Keep this process on ``threads`` of the cores it may use, before JAX's CPU backend
    starts (after, it changes nothing and is skipped).

    XLA's CPU client sizes its thread pool by the cores in the process's affinity mask, not
    by ``intra_op_parallelism_threads``; the pool's size changes how work is split, and so
    the rounding of a run: the same Hopper-v5 seed gave an evaluation of 308.25 at 10k steps
    with both of two cores allowed and 372.71 pinned to one (docs/experiments/learner.md).
    Pinned to ``threads`` cores, a run's numbers depend on ``--threads`` only, so that a grid
    worker (pinned to its core) and ``gapref train --threads 1`` give the same run. The cores
    are taken round-robin from the process id, so that runs started side by side spread out;
    with fewer cores than ``threads`` the mask is left as it is.
    """
    if not hasattr(os, "sched_setaffinity") or _backend_started():
        return
    allowed = sorted(os.sched_getaffinity(0))
    if len(allowed) <= threads:
        return
    start = os.getpid() % len(allowed)
    os.sched_setaffinity(0, {allowed[(start + i) % len(allowed)] for i in range(threads)})


def _backend_started() -> bool:
    """Whether JAX's CPU backend (and its thread pool) already exists in this process."""
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge

    return bool(getattr(xla_bridge, "_backends", None))
