"""Where the teleoperation page is served: by default on this machine only.

Light (standard library only), so the command line reads its defaults without loading viser.
"""

from __future__ import annotations

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LOOPBACK_HOSTS", "is_loopback"]

#: The address the page is served on unless the user names another: this machine only.
DEFAULT_HOST = "127.0.0.1"
#: The page's TCP port.
DEFAULT_PORT = 8080
#: Names of this machine; any other host lets whoever reaches the port drive the robot.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    """Whether `host` serves this machine only."""
    return host in LOOPBACK_HOSTS
