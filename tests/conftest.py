"""Shared fixtures: small fake segments and a seeded generator."""

from __future__ import annotations

import os

import numpy as np
import pytest

from gapref.jaxsetup import configure_jax

os.environ.setdefault("MUJOCO_GL", "egl")
configure_jax(1, pin=False)  # before JAX is imported; subprocesses inherit the flags


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


# Test helpers (tests/toy.py) import as a plain module.
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
