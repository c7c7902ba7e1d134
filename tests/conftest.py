"""Shared fixtures: an empty scene (robot and floor only) for robot-level tests."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from hmc_app.sim.simulation import Simulation
from hmc_app.sim.tasks.task import Task, TaskStatus
from hmc_app.sim.whole_body import WholeBodyCommand


class EmptyScene(Task):
    """The robot on the floor with nothing else: for robot and controller tests."""

    name = "empty"
    time_limit = 60.0

    def __init__(self, *, whole_body: WholeBodyCommand | None = None, **kw) -> None:
        self._wb = whole_body or WholeBodyCommand()
        super().__init__(**kw)

    def sample_params(self, rng, variation):
        return None

    def build(self, spec) -> None:
        pass

    def status(self, model, data, ctx) -> TaskStatus:
        return TaskStatus(False, None)

    def initial_whole_body(self) -> WholeBodyCommand:
        return self._wb


@pytest.fixture
def empty_sim() -> Simulation:
    return Simulation(EmptyScene())


def run(sim: Simulation, seconds: float, each=None) -> None:
    """Step `sim` for `seconds`, calling `each(sim)` before every tick."""
    for _ in range(int(round(seconds / sim.control_dt))):
        if each is not None:
            each(sim)
        sim.step()
