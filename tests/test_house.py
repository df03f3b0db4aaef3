"""The house's rule that code review would otherwise have to catch: no module over 400 lines.
(What each command imports: tests/test_export.py.)"""

from __future__ import annotations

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
