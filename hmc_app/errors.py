"""Typed errors. Every error the package raises on purpose derives from `HmcError`,
so the CLI can print a one-line message for a user's mistake instead of a traceback."""

from __future__ import annotations

__all__ = [
    "HmcError",
    "ConfigError",
    "RobotDescriptionError",
    "CommandError",
    "SimulationInstabilityError",
    "UnknownNameError",
    "DatasetError",
    "WebAssetError",
]


class HmcError(Exception):
    """Root of every error hmc_app raises deliberately."""


class ConfigError(HmcError, ValueError):
    """A configuration value is out of range or of the wrong kind; the message names the field."""


class RobotDescriptionError(HmcError):
    """A robot description (for example a user's `--robot-xml`) cannot be used."""


class CommandError(HmcError, ValueError):
    """A motor or whole-body command was rejected (non-finite, wrong shape); the last valid one stays."""


class SimulationInstabilityError(HmcError):
    """The physics diverged (a MuJoCo warning or a non-finite state); the episode ends."""


class UnknownNameError(HmcError, KeyError):
    """An unknown task, variation or joint name; the message lists the valid ones."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class DatasetError(HmcError):
    """A dataset cannot be built or loaded; the message names the path and the problem."""


class WebAssetError(ConfigError):
    """The page's assets folder (`web_assets/`) is missing, or a file in it is missing or
    malformed; the message names the file (and the field)."""
