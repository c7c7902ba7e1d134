"""Sensed events that end a script's phase: what a teleoperator watches for.

A scripted expert changes phase the way an operator does: on something the robot senses,
not on a clock. Each `Trigger` reads a `Sensed` snapshot, taken at every operator command
(50 Hz) from what a real G1 reports and the controller derives from it:

* ``palm_position`` (2, 3) [m]: the palms' positions in the pelvis frame, from the joint
  encoders through the robot's own kinematics (`MetaController.hands`);
* ``palm_force`` (2, 3) [N]: the force the environment exerts on each palm, pelvis frame,
  from the sensorless estimate (`MetaController.palm_wrench`, the first three rows: the
  momentum observer's residual mapped through the palm Jacobian), the quantity the page's
  orange arrows show;
* ``start_position`` (2, 3) [m]: the palms where the phase began;
* ``loaded_position`` (2, 3) [m]: each palm where it first bore a load in this phase, for
  a trigger that asks for it (`Trigger.load_direction`): the first command tick at which
  the palm pushed `LOADED_FORCE` or more along that direction (estimated); NaN until then;
* ``target`` (2, 3) [m]: the segment's end target; ``motion_done``: whether the segment's
  planned motion has reached its end (the target no longer moves).

A trigger fires once its condition has held for ``hold`` seconds without a break (a
debounce: one noisy estimate does not end a phase). The scripts' durations remain as the
timeouts an operator would also give up after; `Segment.timeout`.

Hands are 0 (left) and 1 (right), as everywhere (`hmc_app.vocabulary.HANDS`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from hmc_app.errors import ConfigError

__all__ = ["Sensed", "Trigger", "Arrived", "Contact", "Moved", "AllOf", "LOADED_FORCE"]


#: The estimated palm force [N] from which a palm counts as bearing a load (`Sensed.loaded_position`).
LOADED_FORCE = 5.0


@dataclass(frozen=True)
class Sensed:
    """What the script senses at one command tick (see the module docstring for units)."""

    palm_position: np.ndarray
    palm_force: np.ndarray
    start_position: np.ndarray
    target: np.ndarray
    motion_done: bool
    loaded_position: np.ndarray = field(default_factory=lambda: np.full((2, 3), np.nan))


def _hands(hand: int | None) -> tuple[int, ...]:
    if hand is None:
        return (0, 1)
    if hand not in (0, 1):
        raise ConfigError(f"trigger hand must be 0 (left), 1 (right) or None (both), got {hand!r}")
    return (int(hand),)


def _unit(direction) -> np.ndarray:
    d = np.asarray(direction, dtype=float).reshape(3)
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or n < 1e-9:
        raise ConfigError(f"trigger direction must be a non-zero 3-vector, got {direction!r}")
    return d / n


@dataclass(frozen=True)
class Trigger(ABC):
    """A sensed condition. hold: how long [s] it must hold without a break before the
    phase ends (the script debounces it; `ScriptedExpert.act`)."""

    hold: float = 0.06

    @abstractmethod
    def condition(self, s: Sensed) -> bool:
        """Whether the condition holds in this snapshot."""

    @abstractmethod
    def describe(self) -> str:
        """One line for the recording's phase table, e.g. ``"contact: right palm pushing 5 N along -z"``."""

    def load_direction(self) -> np.ndarray | None:
        """The unit direction (pelvis frame) along which `Sensed.loaded_position` is taken,
        or None: the trigger does not read it."""
        return None


@dataclass(frozen=True)
class Arrived(Trigger):
    """The planned motion is done and the palm(s) are within `tolerance` [m] of the target:
    the operator sees the hand where it was sent."""

    hand: int | None = None
    tolerance: float = 0.02

    def condition(self, s: Sensed) -> bool:
        if not s.motion_done:
            return False
        return all(np.linalg.norm(s.palm_position[h] - s.target[h]) <= self.tolerance for h in _hands(self.hand))

    def describe(self) -> str:
        return f"arrived: {_name(self.hand)} within {100 * self.tolerance:.1f} cm of the target"


@dataclass(frozen=True)
class Contact(Trigger):
    """The estimated force that the palm(s) push along `direction` (pelvis frame) reaches
    `force` [N]: -F_env . d >= force, with F_env the environment's force on the palm. A
    hand pressing down (direction -z) on a table reads the table's upward reaction."""

    hand: int | None = None
    direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    force: float = 5.0

    def __post_init__(self) -> None:
        _hands(self.hand)
        _unit(self.direction)
        if not (np.isfinite(self.force) and self.force > 0):
            raise ConfigError(f"Contact.force must be a positive number of newtons, got {self.force!r}")

    def condition(self, s: Sensed) -> bool:
        d = _unit(self.direction)
        return all(float(-s.palm_force[h] @ d) >= self.force for h in _hands(self.hand))

    def describe(self) -> str:
        return f"contact: {_name(self.hand)} pushing {self.force:.0f} N along {_axis(self.direction)}"


@dataclass(frozen=True)
class Moved(Trigger):
    """The palm(s) have moved `distance` [m] along `direction` (pelvis frame) since the
    phase began: the hand is down in the slot, the drawer has come out past its latch,
    the bottle has risen. from_load: measure from where the palm first pushed
    `LOADED_FORCE` along `direction` in the phase (`Sensed.loaded_position`) instead, and
    not before: a hand that still has to travel to the handle it will pull has not moved
    the handle."""

    hand: int | None = None
    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    distance: float = 0.02
    from_load: bool = False

    def __post_init__(self) -> None:
        _hands(self.hand)
        _unit(self.direction)
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ConfigError(f"Moved.distance must be a positive number of metres, got {self.distance!r}")

    def load_direction(self) -> np.ndarray | None:
        return _unit(self.direction) if self.from_load else None

    def condition(self, s: Sensed) -> bool:
        d = _unit(self.direction)
        start = s.loaded_position if self.from_load else s.start_position
        # A NaN start (no load yet) compares False.
        return all(float((s.palm_position[h] - start[h]) @ d) >= self.distance for h in _hands(self.hand))

    def describe(self) -> str:
        since = f" since it pushed {LOADED_FORCE:.0f} N that way" if self.from_load else ""
        return f"moved: {_name(self.hand)} {100 * self.distance:.1f} cm along {_axis(self.direction)}{since}"


@dataclass(frozen=True)
class AllOf(Trigger):
    """Every one of `triggers` holds at once (each hand pushing its own way, say)."""

    triggers: tuple[Trigger, ...] = ()

    def __post_init__(self) -> None:
        if not self.triggers:
            raise ConfigError("AllOf needs at least one trigger")
        loads = {tuple(d) for t in self.triggers if (d := t.load_direction()) is not None}
        if len(loads) > 1:
            raise ConfigError(
                "AllOf: the script keeps one loaded position per phase, so its triggers' loads need one direction"
            )

    def load_direction(self) -> np.ndarray | None:
        return next((d for t in self.triggers if (d := t.load_direction()) is not None), None)

    def condition(self, s: Sensed) -> bool:
        return all(t.condition(s) for t in self.triggers)

    def describe(self) -> str:
        return " and ".join(t.describe() for t in self.triggers)


def _name(hand: int | None) -> str:
    return {None: "both palms", 0: "left palm", 1: "right palm"}[hand]


def _axis(direction) -> str:
    d = _unit(direction)
    names = ("x", "y", "z")
    k = int(np.argmax(np.abs(d)))
    if abs(abs(d[k]) - 1.0) < 1e-6:
        return ("+" if d[k] > 0 else "-") + names[k]
    return "(" + ", ".join(f"{v:.2f}" for v in d) + ")"
