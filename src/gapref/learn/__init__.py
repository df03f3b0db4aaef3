"""The JAX learning core: flax networks, optax optimisers, each update one jitted pure function.

``nets``: the MLPs, their ensembles and batch renormalisation; ``sac``: SAC's config, state
and one update; ``policy``, ``losses``, ``buffers`` (device batches and replay), ``pebble``
and ``agent`` (the jitted multi-step calls, the ``SAC`` wrapper); ``reward_model`` and
``discriminator``. :func:`configure_jax` sets a process up before JAX compiles anything (this
package imports nothing heavy itself).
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
