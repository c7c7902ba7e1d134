"""Where the teleoperation page is served: by default on this machine only.

Light (standard library only), so the command line reads its defaults without loading viser.
"""

from __future__ import annotations

import socket

from hmc_app.errors import ConfigError

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "LOOPBACK_HOSTS", "is_loopback", "check_port_free", "free_port"]

#: The address the page is served on unless the user names another: this machine only.
DEFAULT_HOST = "127.0.0.1"
#: The page's TCP port.
DEFAULT_PORT = 8080
#: Names of this machine; any other host lets whoever reaches the port drive the robot.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")


def is_loopback(host: str) -> bool:
    """Whether `host` serves this machine only."""
    return host in LOOPBACK_HOSTS


def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port on `host` that nothing listens on now (the system's pick), for a page a
    benchmark, a fault injection or a test serves."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def check_port_free(host: str, port: int) -> None:
    """Raise `ConfigError` if `port` on `host` cannot be listened on (another server holds
    it): the page is never moved silently to another port, where a bookmarked address
    would reach the other server instead."""
    if not (isinstance(port, int) and 1 <= port <= 65535):
        raise ConfigError(f"--port must be a TCP port in 1..65535, got {port}")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # As the server binds: a port left in TIME_WAIT by a server that just stopped is
        # free again; one another server listens on is not.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError(
                f"cannot serve on {host}:{port}: {exc.strerror or exc} (another hmc teleop? choose --port)"
            ) from None
