"""The house's rules that code review would otherwise have to catch: no module over 400 lines,
and `gapref train` parses its flags without the grid's tables and plots."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).parent.parent / "src" / "gapref"
MAX_LINES = 400


def test_no_module_is_over_400_lines() -> None:
    sizes = {
        p.relative_to(SRC): len(p.read_text(encoding="utf-8").splitlines())
        for p in SRC.rglob("*.py")
    }
    assert len(sizes) > 50  # the whole package was read
    over = {str(p): n for p, n in sizes.items() if n > MAX_LINES}
    assert not over, f"modules over {MAX_LINES} lines: {over}"


def test_train_parses_its_flags_without_the_grids_tables_and_plots() -> None:
    """``gapref train --help`` (and so every run's start) loads no matplotlib, no scipy.stats
    and none of gapref.experiments' tables: a run imports them only to write its report."""
    probe = (
        "import sys\n"
        "from gapref.cli import main\n"
        "try:\n"
        "    main(['train', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = {'matplotlib', 'scipy.stats', 'gapref.experiments.aggregate',\n"
        "         'gapref.experiments.reproduce'}\n"
        "print(sorted(heavy & set(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip().splitlines()[-1] == "[]", out
