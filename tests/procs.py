"""Helpers for the tests that kill a real gapref process at a chosen moment."""

from __future__ import annotations

import socket
import subprocess
import time
from collections.abc import Callable


def wait_for(
    condition: Callable[[], bool], proc: subprocess.Popen[bytes], timeout: float = 120
) -> bool:
    """Poll ``condition`` until it holds (True) or ``proc`` exits or ``timeout`` s pass (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if condition():
            return True
        time.sleep(0.002)
    return False


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
