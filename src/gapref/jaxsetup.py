"""Set a process up for JAX on CPU before anything compiles: XLA's threads, the compile cache.

The learning itself lives in two packages, one for each kind of learning: :mod:`gapref.rl`
(the policy learner) and :mod:`gapref.preference` (what is learned from the person).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path


def configure_jax(threads: int) -> None:
    """Set up this process's JAX CPU learner: ``threads`` XLA threads and a compilation cache.

    Must run before JAX computes anything: XLA reads its flags once, when its CPU backend
    starts (the configs import JAX's modules, which start nothing). A thread count the user
    put in XLA_FLAGS is left alone. Compiled updates are kept in JAX's persistent cache
    (``$XDG_CACHE_HOME/gapref/jax``, or ``JAX_COMPILATION_CACHE_DIR`` if set): a run, a
    resumed run or a grid worker then starts in seconds instead of compiling every update
    again.
    """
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
