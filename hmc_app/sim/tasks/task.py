"""The task interface: scene objects, seeded variations, success and failure from ground truth.

World frame convention for every task: the floor is z = 0, the robot's pelvis starts at
x = y = 0 facing +x; task objects stand in front of it (x > 0).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np

from hmc_app.errors import UnknownNameError
from hmc_app.sim.contacts import ContactTable
from hmc_app.sim.whole_body import WholeBodyCommand
from hmc_app.vocabulary import VARIATIONS

__all__ = ["Task", "TaskStatus", "TaskContext", "JointValues", "VARIATIONS"]


class JointValues(Mapping):
    """A read-only view of a per-joint array by joint name (no copy: it follows the array)."""

    def __init__(self, joints: tuple[str, ...], values: np.ndarray) -> None:
        self._index = {j: i for i, j in enumerate(joints)}
        self._values = values

    def __getitem__(self, joint: str) -> float:
        return float(self._values[self._index[joint]])

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def array(self) -> np.ndarray:
        return self._values

    def indices(self, joints) -> np.ndarray:
        """Positions of `joints` in `array()` (for vectorised reads every tick)."""
        return np.array([self._index[j] for j in joints])


@dataclass
class TaskContext:
    """What the simulator knows beyond MjData that a task's checks may use:
    time [s] since reset and the motor temperatures [deg C] by joint name (a live view),
    with the over-temperature limit [deg C], and the contacts of the current state (read
    once per step by the simulator; query them here rather than scanning MjData again)."""

    time: float
    motor_temperature: JointValues
    overheat_limit: float
    contacts: ContactTable


@dataclass(frozen=True)
class TaskStatus:
    """success: the task's goal is met; failure: reason string when a failure detector
    fired, else None; stages: named stage flags (True once reached); metrics: numbers worth
    plotting (forces in [N], fractions, heights in [m]); done: success, failure or timeout."""

    success: bool
    failure: str | None
    stages: dict[str, bool] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    timed_out: bool = False

    @property
    def done(self) -> bool:
        return self.success or self.failure is not None or self.timed_out


class Task(ABC):
    """One contact-rich task. Subclasses set `name`, `time_limit` [s] and implement the
    hooks; everything random comes from `self.rng`, seeded by `seed`, so a (variation,
    seed) pair always builds the same scene."""

    name: ClassVar[str]
    time_limit: ClassVar[float]

    def __init__(self, *, variation: str = "seen", seed: int = 0) -> None:
        if variation not in VARIATIONS:
            raise UnknownNameError(f"unknown variation {variation!r}; valid: {', '.join(VARIATIONS)}")
        self.variation = variation
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.params = self.sample_params(self.rng, variation)

    @abstractmethod
    def sample_params(self, rng: np.random.Generator, variation: str) -> Any:
        """Draw this episode's physical parameters (a frozen dataclass) from the variation set."""

    @abstractmethod
    def build(self, spec: mujoco.MjSpec) -> None:
        """Add the task's bodies, joints and geoms to `spec.worldbody` (names prefixed with
        the task's object names, e.g. `table`, `bottle`, `drawer`)."""

    def bind(self, model: mujoco.MjModel) -> None:
        """Look up ids in the compiled model (called once after compile)."""

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Put the objects in their initial state and clear the task's internal state."""

    def before_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Apply task forces before a physics step (e.g. a magnetic latch on qfrc_applied)."""

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> None:
        """Update internal state after a control tick (e.g. erased marker cells)."""

    @abstractmethod
    def status(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> TaskStatus:
        """Success, failure and stage flags from simulator ground truth."""

    def initial_whole_body(self) -> WholeBodyCommand:
        """Lower-body command at reset (e.g. a crouch for the drawer)."""
        return WholeBodyCommand()

    def initial_arm_posture(self) -> dict[str, float]:
        """Arm and waist joint angles [rad] at reset, by joint name (unnamed: home posture)."""
        return {}
