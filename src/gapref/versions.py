"""Which simulator and learner a run ran on: ``versions.json`` in its folder.

A grid compares cells run days apart, and a newer MuJoCo changes the simulation under the
same seed, so each run records the versions of what decides its numbers when it starts, and
a resumed run says so when it goes on under different ones (its later steps would not
continue the same experiment). ``constraints.txt`` pins the versions the docs were measured
with.
"""

from __future__ import annotations

import platform
import subprocess
from importlib import metadata
from pathlib import Path

#: The distributions whose versions decide a run's numbers: the physics, the env, the learner.
PACKAGES = (
    "gapref",
    "mujoco",
    "gymnasium",
    "jax",
    "jaxlib",
    "flax",
    "optax",
    "numpy",
    "dm-control",
    "shimmy",
)


def installed_versions() -> dict[str, str]:
    """Python's version, each of :data:`PACKAGES`' installed versions ("absent" if not) and,
    where gapref is imported from a git checkout, its commit (``gapref_commit``)."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "absent"
    if commit := source_commit():
        versions["gapref_commit"] = commit
    return versions


def source_commit() -> str | None:
    """The commit of the checkout gapref's code is imported from, ``+changes`` when its
    tracked files differ from it; None outside a git checkout or without git."""
    source = Path(__file__).resolve().parent
    try:
        head = _git(source, "rev-parse", "HEAD")
        changed = _git(source, "status", "--porcelain", "--untracked-files=no", "--", ".")
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+changes" if changed else "")


def _git(cwd: Path, *args: str) -> str:
    done = subprocess.run(
        ["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True
    )
    return done.stdout.strip()


def changed_versions(recorded: dict[str, str], now: dict[str, str]) -> list[str]:
    """One ``name recorded -> now`` entry per package whose version differs, in ``now``'s
    order; a package the record lacks (an older run's) is not a change. A resume on other
    gapref code is the ordinary case (a fix, then ``--resume``), so its commit is not one."""
    return [
        f"{name} {recorded[name]} -> {version}"
        for name, version in now.items()
        if name in recorded and recorded[name] != version and name != "gapref_commit"
    ]
