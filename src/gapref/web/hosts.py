"""Where the labeling page may listen: loopback unless a person allows other machines.

Imports nothing heavy: ``gapref label`` and the trainer's page check an address before
anything else starts.
"""

from __future__ import annotations

import ipaddress

from gapref.errors import ConfigError


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only: ``localhost`` or a loopback IP address."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # any other hostname may resolve to another machine


def check_host(host: str, port: int, allow_remote: bool) -> None:
    """ConfigError unless the labeling page's address is loopback or explicitly allowed."""
    if not 0 < port < 65536:
        raise ConfigError(f"--port {port} is not accepted; use a port from 1 to 65535.")
    if not is_loopback(host) and not allow_remote:
        raise ConfigError(
            f"--host {host} is not a loopback address; pass --allow-remote to serve the labeling "
            f"page to other machines (every call still needs the run's token)."
        )
