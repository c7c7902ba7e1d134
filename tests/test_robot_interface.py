"""RobotInterface over the simulator: the SDK2 law, clamping, rejection of bad commands,
instability reporting, gravity compensation with the robot-side model, the camera."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hmc_app.errors import CommandError, SimulationInstabilityError
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS, torque_limits
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.robot.robot_model import RobotModel
from hmc_app.sim.sim_robot import SimRobot
from tests.conftest import run

N = len(UPPER_BODY_JOINTS)


def test_applied_torque_follows_sdk2_law(empty_sim):
    robot = SimRobot(empty_sim)
    s0 = robot.read()
    rng = np.random.default_rng(0)
    cmd = MotorCommand(
        s0.q + rng.uniform(-0.05, 0.05, N),
        rng.uniform(-0.2, 0.2, N),
        np.full(N, 20.0),
        np.full(N, 0.5),
        rng.uniform(-1, 1, N),
    )
    robot.write(cmd)
    robot.step()
    s = robot.read()
    # The actuator force is evaluated on the state at the start of the step; recompute it from
    # the state the step began with (s0) as SDK2 would on the motor driver.
    expected = cmd.kp * (cmd.q_d - s0.q) + cmd.kd * (cmd.dq_d - s0.dq) + cmd.tau_ff
    np.testing.assert_allclose(
        s.tau, np.clip(expected, -torque_limits(UPPER_BODY_JOINTS), torque_limits(UPPER_BODY_JOINTS)), atol=1e-9
    )


def test_torque_is_clamped_to_motor_limits(empty_sim):
    robot = SimRobot(empty_sim)
    robot.write(MotorCommand.torque(np.full(N, 1000.0)))
    robot.step()
    np.testing.assert_allclose(robot.read().tau, torque_limits(UPPER_BODY_JOINTS))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_is_rejected_and_last_valid_command_stays(empty_sim, bad):
    robot = SimRobot(empty_sim)
    good = MotorCommand.torque(np.full(N, 0.5))
    robot.write(good)
    tau = np.full(N, 0.5)
    tau[4] = bad
    with pytest.raises(CommandError, match="not finite"):
        robot.write(MotorCommand.torque(tau))
    # Even a command object whose arrays were altered after construction is refused.
    sneaky = MotorCommand.torque(np.full(N, 0.5))
    sneaky.tau_ff[2] = bad
    with pytest.raises(CommandError):
        robot.write(sneaky)
    robot.step()
    np.testing.assert_allclose(robot.read().tau, 0.5)


def test_divergence_ends_the_episode_with_a_reason(empty_sim):
    empty_sim.data.qvel[10] = 1e12  # what an exploding simulation looks like
    with pytest.raises(SimulationInstabilityError, match="unstable"):
        run(empty_sim, 0.1)
    assert empty_sim.episode_end is not None
    with pytest.raises(SimulationInstabilityError, match="ended"):
        empty_sim.step()
    empty_sim.reset()
    run(empty_sim, 0.05)


def test_gravity_compensation_from_robot_model_holds_the_arms(empty_sim):
    """tau_ff = tau_gravity(q) from the pinocchio model with light damping keeps the palms
    still (drift under 1 cm in 2 s): the model and the simulator agree about the robot."""
    robot = SimRobot(empty_sim)
    model = RobotModel(empty_sim.model)
    run(empty_sim, 1.0)  # let the stance and the arms settle
    start = {s: empty_sim.data.site(s).xpos.copy() for s in ("left_palm", "right_palm")}

    # The waist holds its posture (a free torso would lean on any disturbance); the arms get
    # gravity compensation and light damping only: no stiffness.
    q_waist = robot.read().q[:3]
    kp = np.r_[np.full(3, 200.0), np.zeros(N - 3)]

    def gravity_comp(_):
        s = robot.read()
        model.update(s.q, s.dq, s.imu_quat)
        q_d = np.r_[q_waist, np.zeros(N - 3)]
        robot.write(MotorCommand(q_d, np.zeros(N), kp, np.full(N, 0.3), model.gravity_torques()))

    run(empty_sim, 2.0, gravity_comp)
    for site, p0 in start.items():
        drift = np.linalg.norm(empty_sim.data.site(site).xpos - p0)
        assert drift < 0.01, f"{site} drifted {drift * 100:.1f} cm"


def test_without_gravity_compensation_the_arms_fall(empty_sim):
    """The counterpart of the test above: the same damping alone lets the arms drop."""
    robot = SimRobot(empty_sim)
    run(empty_sim, 0.3)
    p0 = empty_sim.data.site("left_palm").xpos.copy()
    robot.write(MotorCommand(np.zeros(N), np.zeros(N), np.zeros(N), np.full(N, 0.3), np.zeros(N)))
    run(empty_sim, 2.0)
    assert np.linalg.norm(empty_sim.data.site("left_palm").xpos - p0) > 0.03


def test_state_reports_imu_and_temperatures(empty_sim):
    robot = SimRobot(empty_sim)
    run(empty_sim, 0.2)
    s = robot.read()
    assert s.q.shape == s.dq.shape == s.tau.shape == (N,)
    np.testing.assert_allclose(np.abs(s.imu_quat), [1, 0, 0, 0], atol=0.05)  # standing upright
    assert np.all(s.motor_temperature >= 24.9)


def test_head_camera_renders_the_scene_in_front(empty_sim):
    robot = SimRobot(empty_sim, camera_size=(60, 106))
    try:
        rgb = robot.read(camera=True).rgb
    except mujoco.FatalError as exc:  # pragma: no cover - machines without EGL
        pytest.skip(f"no OpenGL context: {exc}")
    assert rgb is not None
    assert rgb.shape == (60, 106, 3) and rgb.dtype == np.uint8
    assert rgb.std() > 3  # floor and the robot's own arms, not a blank frame
    robot.close()
