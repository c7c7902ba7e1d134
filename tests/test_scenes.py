"""Every task scene: MuJoCo Menagerie's test (compiles and steps one simulated second under
random torques with no MuJoCo warnings), determinism from the seed, and clear errors for
unknown names."""

from __future__ import annotations

import numpy as np
import pytest

from hmc_app.errors import UnknownNameError
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS, torque_limits
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.sim.simulation import Simulation
from hmc_app.sim.tasks import TASKS, make_task

LIMITS = torque_limits(UPPER_BODY_JOINTS)


@pytest.mark.parametrize("variation", ["seen", "unseen"])
@pytest.mark.parametrize("task", list(TASKS))
def test_scene_steps_one_second_under_random_torques_without_warnings(task, variation):
    sim = Simulation(task, variation=variation, seed=7)
    rng = np.random.default_rng(0)
    for _ in range(int(1.0 / sim.control_dt)):
        sim.set_upper_command(MotorCommand.torque(rng.uniform(-0.3, 0.3, len(LIMITS)) * LIMITS))
        sim.step()  # raises SimulationInstabilityError on any MuJoCo warning
    assert sim.episode_end is None
    assert all(w.number == 0 for w in sim.data.warning)
    assert np.isfinite(sim.data.qpos).all()


@pytest.mark.parametrize("task", list(TASKS))
def test_same_seed_builds_the_same_scene_and_another_seed_differs(task):
    a, b, c = (Simulation(task, seed=s) for s in (3, 3, 4))
    assert a.task.params == b.task.params
    np.testing.assert_array_equal(a.model.geom_pos, b.model.geom_pos)
    np.testing.assert_array_equal(a.model.geom_size, b.model.geom_size)
    assert a.task.params != c.task.params


@pytest.mark.parametrize("task", list(TASKS))
def test_reset_restores_the_initial_state(task):
    sim = Simulation(task, seed=1)
    q0 = sim.data.qpos.copy()
    for _ in range(100):
        sim.step()
    sim.reset()
    np.testing.assert_allclose(sim.data.qpos, q0)
    assert sim.time == 0.0


def test_unknown_task_and_variation_list_the_valid_names():
    with pytest.raises(UnknownNameError, match="wipe_table, lift_bottle, open_drawer"):
        make_task("sweep_floor")
    with pytest.raises(UnknownNameError, match="seen, unseen"):
        make_task("lift_bottle", variation="novel")
