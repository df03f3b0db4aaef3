"""Keep a grid's finished cells: copy each done cell's config.json, metrics.jsonl and
versions.json.

A grid's output folder (``results/``) is not committed, and its checkpoints are large; what a
table or plot needs from a finished cell is its config and its metrics. This copies those of
every finished cell from SRC to DST (a folder under ``benchmarks/results/``), and with
``--restore`` the other way, so that a restarted ``gapref reproduce`` skips them:

    python benchmarks/keep_cells.py results/robust100k benchmarks/results/robust100k
    python benchmarks/keep_cells.py benchmarks/results/robust100k results/robust100k --restore

A cell is finished when its last metrics row says so; cells still running are left alone, and
``--restore`` never overwrites a cell that already exists at DST.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from gapref.experiments.backends import run_state
from gapref.rundir import CONFIG, METRICS, VERSIONS


def finished_cells(root: Path) -> list[Path]:
    """The run folders under ``root`` whose last metrics row marks the run done."""
    return [c.parent for c in sorted(root.rglob("config.json")) if run_state(c.parent) == "done"]


def keep(src: Path, dst: Path, restore: bool = False) -> list[Path]:
    """Copy each finished cell's config and metrics from ``src`` to ``dst``; returns them."""
    copied = []
    for cell in finished_cells(src):
        target = dst / cell.relative_to(src)
        if restore and (target / "config.json").exists():
            continue
        target.mkdir(parents=True, exist_ok=True)
        for name in (CONFIG, METRICS, VERSIONS):
            if (cell / name).is_file():  # versions.json: runs from before it was written lack it
                shutil.copy2(cell / name, target / name)
        copied.append(target)
    return copied


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", type=Path, help="a grid's output folder")
    parser.add_argument("dst", type=Path, help="where the finished cells go")
    parser.add_argument(
        "--restore", action="store_true", help="copy back into a grid's folder (skip existing)"
    )
    args = parser.parse_args()
    if not args.src.is_dir():
        parser.error(f"{args.src} is not a folder")
    copied = keep(args.src, args.dst, args.restore)
    for cell in copied:
        print(cell)
    print(f"{len(copied)} finished cells copied to {args.dst}")


if __name__ == "__main__":
    main()
