"""HMC-Controller against the simulator's ground truth: gravity compensation, Cartesian
stiffness, hybrid force control, the sensorless force estimator, blending, safety."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmc_app.control import (
    EXPERTS,
    CartesianImpedanceProfile,
    ControlTargets,
    ExpertProfiles,
    HybridForcePositionProfile,
    JointImpedanceProfile,
    MetaController,
    MetaControllerConfig,
    PositionProfile,
    check_weights,
)
from hmc_app.control.meta_controller import PALM_WRENCH_SOLVES
from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import RIGHT_ARM_JOINTS, UPPER_BODY_JOINTS, torque_limits
from hmc_app.robot.g1_description import build_g1_spec
from hmc_app.robot.robot_interface import MotorCommand, RobotState
from hmc_app.robot.robot_model import RobotModel
from hmc_app.sim.contacts import contact_force, contacts_between
from hmc_app.sim.sim_robot import SimRobot
from hmc_app.sim.simulation import Simulation
from hmc_app.sim.whole_body import WholeBodyCommand
from tests.conftest import EmptyScene

N = len(UPPER_BODY_JOINTS)
LIMITS = torque_limits(UPPER_BODY_JOINTS)
RATE_STEP = 1000.0 * 0.002  # default torque-rate limit per tick [N m]
# A right-arm reach in front of the robot, clear of the body, where the 6 x 7 palm Jacobian
# is well conditioned (smallest singular value 0.11). Near an elbow angle of 1.3-1.6 rad the
# G1's palm Jacobian is nearly singular; see the controller notes.
REACH = dict(zip(RIGHT_ARM_JOINTS, [-0.18, -0.47, -0.08, -0.46, 0.98, 0.02, 0.18]))
# A right-arm pose over a table at hand height, also well conditioned (0.07).
TABLE_POSE = dict(zip(RIGHT_ARM_JOINTS, [-0.24, -0.35, -0.3, 0.37, 0.77, -0.05, 0.41]))


class ArmScene(EmptyScene):
    """The empty scene with a chosen right-arm posture and, optionally, a table whose top
    lies `table_gap` below the right hand's lowest point."""

    def __init__(
        self,
        posture,
        *,
        table_top: float | None = None,
        waist_pitch: float = 0.0,
        table_xy: tuple[float, float] = (0.40, -0.15),
        table_half: float = 0.3,
    ) -> None:
        self._posture = posture
        self._table_top = table_top
        self._table_xy = table_xy
        self._table_half = table_half
        super().__init__(whole_body=WholeBodyCommand(waist_pitch=waist_pitch))

    def build(self, spec) -> None:
        if self._table_top is None:
            return
        body = spec.worldbody.add_body()
        body.name = "table"
        body.pos = [*self._table_xy, self._table_top - 0.02]
        g = body.add_geom()
        g.name = "table"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [self._table_half, self._table_half, 0.02]
        g.friction = [0.3, 0.005, 0.0001]
        g.priority = 1

    def initial_arm_posture(self):
        return dict(self._posture)


class Rig:
    """A simulator, its RobotInterface and a meta-controller closing the loop."""

    def __init__(self, scene: EmptyScene, config: MetaControllerConfig = MetaControllerConfig()) -> None:
        self.sim = Simulation(scene)
        self.robot = SimRobot(self.sim)
        self.mc = MetaController(RobotModel(self.sim.model), config)
        self.sent: list[np.ndarray] = []
        state = self.robot.read()
        self.robot.write(self.mc.step(state))
        assert self.mc._targets is not None  # the first step set them
        self.start = self.mc._targets  # the bumpless-start targets: the current posture and palm poses
        self.robot.step()

    def run(self, seconds: float, command=None, each=None) -> None:
        for _ in range(int(round(seconds / self.sim.control_dt))):
            state = self.robot.read()
            if command is not None:
                self.mc.set_command(*command(state))
            if each is not None:
                each(self.sim)
            cmd = self.mc.step(state)
            self.sent.append(cmd.tau_ff.copy())
            self.robot.write(cmd)
            self.robot.step()

    def palm_in_pelvis(self, side: str = "right") -> np.ndarray:
        d = self.sim.data
        r = d.xmat[self.sim.model.body("pelvis").id].reshape(3, 3)
        return r.T @ (d.site(f"{side}_palm").xpos - d.xpos[self.sim.model.body("pelvis").id])

    def push_palm(self, force: np.ndarray, side: str = "right"):
        m = self.sim.model

        def apply(sim):
            sim.data.qfrc_applied[:] = 0.0
            mujoco.mj_applyFT(
                m,
                sim.data,
                force,
                np.zeros(3),
                sim.data.site(f"{side}_palm").xpos,
                m.body(f"{side}_wrist_yaw_link").id,
                sim.data.qfrc_applied,
            )

        return apply


def _weights(name: str) -> np.ndarray:
    w = np.zeros(len(EXPERTS))
    w[EXPERTS.index(name)] = 1.0
    return w


# -- experts against ground truth ------------------------------------------------------------


def test_joint_impedance_with_zero_stiffness_holds_the_arms_still():
    rig = Rig(ArmScene({}))
    stiffness = np.r_[np.full(3, 200.0), np.zeros(N - 3)]  # the waist holds, the arms float
    profiles = ExpertProfiles(joint_impedance=JointImpedanceProfile(stiffness=stiffness))
    command = lambda s: (rig.start, profiles, _weights("joint_impedance"))  # noqa: E731
    rig.run(1.0, command)
    start = {side: rig.sim.data.site(f"{side}_palm").xpos.copy() for side in ("left", "right")}
    rig.run(2.0, command)
    for side, p0 in start.items():
        drift = np.linalg.norm(rig.sim.data.site(f"{side}_palm").xpos - p0)
        assert drift < 0.01, f"{side} palm drifted {drift * 100:.2f} cm"


@pytest.mark.parametrize("stiffness", [100.0, 300.0, 1000.0])
def test_cartesian_impedance_apparent_stiffness_matches_the_command(stiffness):
    rig = Rig(ArmScene(REACH))
    profiles = ExpertProfiles(cartesian_impedance=CartesianImpedanceProfile.uniform(stiffness))
    command = lambda s: (rig.start, profiles, _weights("cartesian_impedance"))  # noqa: E731
    rig.run(0.8, command)
    force = 0.015 * stiffness  # a push that should move the palm 1.5 cm
    for direction in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, -1.0]):
        direction = np.array(direction)
        p0 = rig.palm_in_pelvis()
        rig.run(1.2, command, rig.push_palm(force * direction))
        moved = (rig.palm_in_pelvis() - p0) @ direction
        apparent = force / moved
        assert apparent == pytest.approx(stiffness, rel=0.15), f"K={stiffness} along {direction}: {apparent:.0f} N/m"
        rig.sim.data.qfrc_applied[:] = 0.0
        rig.run(0.8, command)


def _table_rig(
    config: MetaControllerConfig = MetaControllerConfig(),
    posture=TABLE_POSE,
    waist_pitch: float = 0.3,
    side: str = "right",
) -> Rig:
    """`posture` with a table top 1.5 cm below the `side` hand's lowest point (a 12 cm
    square under the hand for the left hand or a posture other than `TABLE_POSE`)."""
    probe = Simulation(ArmScene(posture, waist_pitch=waist_pitch))
    mujoco.mj_kinematics(probe.model, probe.data)
    g = probe.model.geom(f"{side}_hand_collision").id
    centre, axis = probe.data.geom_xpos[g], probe.data.geom_xmat[g].reshape(3, 3)[:, 2]
    radius, half = probe.model.geom_size[g][:2]
    lowest = min((centre + s * half * axis)[2] for s in (-1, 1)) - radius
    if posture is TABLE_POSE and side == "right":
        scene = ArmScene(posture, table_top=lowest - 0.015, waist_pitch=waist_pitch)
    else:  # small, so that it stays clear of the legs under a low hand
        scene = ArmScene(
            posture, table_top=lowest - 0.015, waist_pitch=waist_pitch, table_xy=tuple(centre[:2]), table_half=0.06
        )
    return Rig(scene, config)


def _mirrored(right_posture: dict[str, float]) -> dict[str, float]:
    """The left arm's mirror image of a right-arm posture (roll and yaw joints change sign)."""
    out = {}
    for name, q in right_posture.items():
        sign = -1.0 if ("roll" in name or "yaw" in name) else 1.0
        out[name.replace("right_", "left_")] = sign * q
    return out


@pytest.mark.parametrize("solve", PALM_WRENCH_SOLVES)
def test_hybrid_force_control_presses_the_set_force_while_sliding(solve):
    """f_d = 15 N down on a table while the palm slides 10 cm: the simulator's contact
    force stays within 10 % of f_d in steady state, with either palm-wrench solve."""
    rig = _table_rig(MetaControllerConfig(palm_wrench_solve=solve))
    m = rig.sim.model
    table = np.arange(m.ngeom) == m.geom("table").id
    robot_geoms = m.body_rootid[m.geom_bodyid] == m.body("pelvis").id
    profiles = ExpertProfiles(hybrid=HybridForcePositionProfile.pressing("right", [0.0, 0.0, -1.0], 15.0))
    t0 = {"start": None}
    normal: list[tuple[float, float]] = []

    def command(state):
        if t0["start"] is None:
            t0["start"] = state.time
        slide = 0.10 * np.clip((state.time - t0["start"] - 1.5) / 2.0, 0.0, 1.0)
        pos = rig.start.palm_position.copy()
        pos[1, 1] += slide  # along +y, in the pelvis frame
        return ControlTargets(rig.start.q_d, rig.start.dq_d, pos, rig.start.palm_rotation), profiles, _weights("hybrid")

    def measure(sim):
        idx, _ = contacts_between(sim.data, robot_geoms, table)
        normal.append((sim.time, sum(contact_force(m, sim.data, i)[0] for i in idx)))

    y0 = rig.sim.data.site("right_palm").xpos[1]
    rig.run(4.5, command, measure)
    t, f = np.array(normal).T
    slid = rig.sim.data.site("right_palm").xpos[1] - y0
    assert slid > 0.08, f"palm slid only {slid * 100:.1f} cm"
    for window in ((1.0, 1.5), (2.0, 3.5), (3.8, 4.5)):  # pressing still, sliding, after the slide
        mean = f[(t >= window[0]) & (t < window[1])].mean()
        print(f"normal force {window}: {mean:.2f} N")
        assert abs(mean - 15.0) < 1.5, f"normal force {mean:.1f} N in {window}"


@pytest.mark.parametrize("solve", PALM_WRENCH_SOLVES)
@pytest.mark.parametrize(
    "posture", [REACH, dict(zip(RIGHT_ARM_JOINTS, [-0.43, -0.16, 0.08, -0.45, 1.13, -0.38, -0.95]))]
)
def test_estimated_palm_force_matches_a_static_push(posture, solve):
    rig = Rig(ArmScene(posture), MetaControllerConfig(palm_wrench_solve=solve))
    profiles = ExpertProfiles(joint_impedance=JointImpedanceProfile.from_joints())
    command = lambda s: (rig.start, profiles, _weights("joint_impedance"))  # noqa: E731
    rig.run(1.0, command)
    bias = np.linalg.norm(rig.mc.palm_wrench[1, :3])
    assert bias < 1.0, f"bias at rest {bias:.2f} N"
    for magnitude, direction in ((10.0, [1, 0, 0]), (20.0, [0, 1, 0]), (30.0, [0, 0, -1]), (15.0, [-1, -1, 1])):
        direction = np.array(direction, dtype=float) / np.linalg.norm(direction)
        applied = magnitude * direction
        rig.run(1.0, command, rig.push_palm(applied))
        estimate = rig.mc.palm_wrench[1, :3]  # wrench of the environment on the palm
        error = np.linalg.norm(estimate) - magnitude
        angle = np.degrees(np.arccos(np.clip(estimate @ applied / (np.linalg.norm(estimate) * magnitude), -1, 1)))
        assert abs(error) <= max(0.15 * magnitude, 2.0), f"{applied}: estimated {estimate}"
        assert angle <= 10.0, f"{applied}: direction off by {angle:.1f} deg"
        rig.sim.data.qfrc_applied[:] = 0.0
        rig.run(0.6, command)


#: The wipe's pressing posture (right arm near straight, waist pitched 0.39 rad): the 6 x 7
#: palm Jacobian over the arm is nearly singular there.
WIPE_PRESS_POSE = dict(zip(RIGHT_ARM_JOINTS, [-0.191, -0.304, -0.919, 1.425, 0.6, -0.937, 1.063]))


def test_in_the_wipes_singular_posture_the_joint_solve_reads_pushes_along_and_across_the_arm():
    """Static pushes at the palm in the posture where the arm-only solve cannot tell a force
    from a moment: the joint solve (all 17 residuals) gets each within 15 % and 10 deg,
    pressing down as on the table and along and across the forearm."""
    rig = Rig(ArmScene(WIPE_PRESS_POSE, waist_pitch=0.387), MetaControllerConfig(palm_wrench_solve="joint"))
    profiles = ExpertProfiles(joint_impedance=JointImpedanceProfile.from_joints())
    command = lambda s: (rig.start, profiles, _weights("joint_impedance"))  # noqa: E731
    rig.run(1.0, command)
    sigma = np.linalg.svd(rig.mc.hands.jacobian[1], compute_uv=False)[-1]
    assert sigma < 0.01, f"not the singular band: sigma_min {sigma:.4f}"
    assert np.linalg.norm(rig.mc.palm_wrench[1, :3]) < 1.0
    forearm = rig.sim.data.site("right_palm").xpos - rig.sim.data.body("right_elbow_link").xpos
    forearm /= np.linalg.norm(forearm)
    across = np.cross(forearm, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    for applied in (15.0 * np.array([0.0, 0.0, 1.0]), 15.0 * forearm, -15.0 * forearm, 15.0 * across):
        rig.run(1.0, command, rig.push_palm(applied))
        estimate = rig.mc.palm_wrench[1, :3]
        error = np.linalg.norm(estimate - applied)
        angle = np.degrees(np.arccos(np.clip(estimate @ applied / (np.linalg.norm(estimate) * 15.0), -1, 1)))
        assert error <= 0.15 * 15.0, f"{applied}: estimated {estimate}"
        assert angle <= 10.0, f"{applied}: direction off by {angle:.1f} deg"
        rig.sim.data.qfrc_applied[:] = 0.0
        rig.run(0.6, command)


def test_a_wrist_pressed_against_its_stop_is_not_read_as_a_palm_force():
    """The right wrist held against its pitch limit by its own joint stiffness (the target
    0.6 rad past the stop): the stop's torque (several N m, the simulator's limit constraint)
    is in that joint's residual. The joint solve leaves a joint at its limit out, so with
    nothing touching it reads no force, and pushes on the palm within 15 % and 10 deg; the
    same residual solved with every joint counted reads a phantom force of several newtons."""
    from hmc_app.control.force_estimator import JOINT_WORK, joint_palm_wrenches_into, joint_prior
    from hmc_app.control.hand_kinematics import ARM_START

    pitch = UPPER_BODY_JOINTS.index("right_wrist_pitch_joint")
    upper = float(Simulation(EmptyScene()).model.joint("right_wrist_pitch_joint").range[1])
    posture = dict(REACH, right_wrist_pitch_joint=upper - 0.02)
    rig = Rig(ArmScene(posture), MetaControllerConfig(palm_wrench_solve="joint"))
    profiles = ExpertProfiles(joint_impedance=JointImpedanceProfile.from_joints())
    q_d = rig.start.q_d.copy()
    q_d[pitch] = upper + 0.6
    pressed = dataclasses.replace(rig.start, q_d=q_d)
    command = lambda s: (pressed, profiles, _weights("joint_impedance"))  # noqa: E731
    rig.run(1.0, command)
    d = rig.sim.data
    assert d.qpos[rig.sim.model.joint("right_wrist_pitch_joint").qposadr[0]] >= upper  # on the stop
    stop = [
        d.efc_force[k]
        for k in range(d.nefc)
        if d.efc_type[k] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT
        and d.efc_id[k] == rig.sim.model.joint("right_wrist_pitch_joint").id
    ]
    assert stop and stop[0] > 1.0, f"the stop's torque {stop}"
    assert rig.mc._row_weight[pitch] == 0.0
    assert np.linalg.norm(rig.mc.palm_wrench[1, :3]) < 1.0, rig.mc.palm_wrench[1]
    counted = np.zeros((2, 6))
    joint_palm_wrenches_into(
        rig.mc.observer.residual,
        rig.mc.hands.jacobian,
        rig.mc._waist_jacobian,
        ARM_START,
        np.ones(N),
        joint_prior(),
        np.zeros(JOINT_WORK),
        counted,
    )
    assert np.linalg.norm(counted[1, :3]) > 3.0, counted[1]
    for applied in (np.array([0.0, 0.0, -15.0]), np.array([10.0, -10.0, 0.0])):
        rig.run(1.0, command, rig.push_palm(applied))
        estimate = rig.mc.palm_wrench[1, :3]
        magnitude = np.linalg.norm(applied)
        angle = np.degrees(np.arccos(np.clip(estimate @ applied / (np.linalg.norm(estimate) * magnitude), -1, 1)))
        assert np.linalg.norm(estimate - applied) <= 0.15 * magnitude, f"{applied}: estimated {estimate}"
        assert angle <= 10.0, f"{applied}: direction off by {angle:.1f} deg"
        rig.sim.data.qfrc_applied[:] = 0.0
        rig.run(0.6, command)


@pytest.mark.parametrize("side", ["right", "left"])
def test_hybrid_presses_the_set_force_on_a_table_where_the_arm_is_singular(side):
    """The wipe's pressing posture, the arm near straight (its palm Jacobian's smallest
    singular value under 0.01): pressing 15 N down with the default (joint) solve, the
    simulator's normal force on the table is within 15 % of the set-point, with either hand."""
    posture = WIPE_PRESS_POSE if side == "right" else _mirrored(WIPE_PRESS_POSE)
    rig = _table_rig(MetaControllerConfig(), posture, 0.387, side)
    h = ("left", "right").index(side)
    sigma = np.linalg.svd(rig.mc.hands.jacobian[h], compute_uv=False)[-1]
    assert sigma < 0.01, f"not the singular band: sigma_min {sigma:.4f}"
    m = rig.sim.model
    table = np.arange(m.ngeom) == m.geom("table").id
    robot_geoms = m.body_rootid[m.geom_bodyid] == m.body("pelvis").id
    assert len(contacts_between(rig.sim.data, robot_geoms, table)[0]) == 0, "the table touches the robot at rest"
    profiles = ExpertProfiles(hybrid=HybridForcePositionProfile.pressing(side, [0.0, 0.0, -1.0], 15.0))
    normal: list[tuple[float, float]] = []

    def measure(sim):
        idx, _ = contacts_between(sim.data, robot_geoms, table)
        normal.append((sim.time, sum(contact_force(m, sim.data, i)[0] for i in idx)))

    rig.run(3.0, lambda s: (rig.start, profiles, _weights("hybrid")), measure)
    t, f = np.array(normal).T
    mean = f[t >= t[0] + 1.5].mean()
    print(f"{side}: normal force {mean:.2f} N, sigma_min {sigma:.4f}")
    assert abs(mean - 15.0) <= 0.15 * 15.0, f"{side}: normal force {mean:.1f} N for 15 N"


def test_the_conditioning_flags_the_arm_solve_in_the_wipes_posture_and_not_the_joint_solve():
    from hmc_app.control.force_estimator import WELL_CONDITIONED

    def conditioning(posture, solve, waist_pitch=0.0):
        rig = Rig(ArmScene(posture, waist_pitch=waist_pitch), MetaControllerConfig(palm_wrench_solve=solve))
        profiles = ExpertProfiles(joint_impedance=JointImpedanceProfile.from_joints())
        rig.run(0.1, lambda s: (rig.start, profiles, _weights("joint_impedance")))
        return rig.mc.palm_wrench_conditioning()[1]

    assert conditioning(WIPE_PRESS_POSE, "arm", 0.387) < WELL_CONDITIONED
    assert conditioning(WIPE_PRESS_POSE, "joint", 0.387) > WELL_CONDITIONED
    assert conditioning(REACH, "arm") > WELL_CONDITIONED


# -- blending and switching ---------------------------------------------------------------


def _max_step(sent: list[np.ndarray]) -> float:
    return float(np.abs(np.diff(np.array(sent), axis=0)).max())


def test_sweeping_the_weights_steps_the_torque_far_less_than_a_hard_switch():
    """Position expert with a target 0.25 rad off on the shoulder vs Cartesian impedance
    holding the current pose: a 0.5 s sweep between them against an instant switch."""

    def scenario(sweep: bool) -> float:
        rig = Rig(ArmScene(REACH), MetaControllerConfig(hard_switch=not sweep))
        q_target = rig.start.q_d.copy()
        q_target[UPPER_BODY_JOINTS.index("right_shoulder_pitch_joint")] -= 0.25
        targets = ControlTargets(q_target, rig.start.dq_d, rig.start.palm_position, rig.start.palm_rotation)
        profiles = ExpertProfiles()
        rig.run(1.0, lambda s: (targets, profiles, _weights("position")))
        rig.sent.clear()
        t_switch = rig.sim.time

        def command(state):
            a = np.clip((state.time - t_switch) / 0.5, 0.0, 1.0) if sweep else 1.0
            return targets, profiles, (1 - a) * _weights("position") + a * _weights("cartesian_impedance")

        rig.run(1.0, command)
        return _max_step(rig.sent)

    soft, hard = scenario(True), scenario(False)
    print(f"max per-tick torque step: sweep {soft:.3f} N m, hard switch {hard:.3f} N m")
    assert soft <= hard / 5


def test_a_stiffness_slider_jump_is_filtered_not_passed_through():
    rig = Rig(ArmScene(REACH))
    targets = ControlTargets(
        rig.start.q_d, rig.start.dq_d, rig.start.palm_position + [[0, 0, 0], [0.0, 0.0, 0.02]], rig.start.palm_rotation
    )
    soft = ExpertProfiles(cartesian_impedance=CartesianImpedanceProfile.uniform(100.0))
    stiff = ExpertProfiles(cartesian_impedance=CartesianImpedanceProfile.uniform(1000.0))
    rig.run(1.0, lambda s: (targets, soft, _weights("cartesian_impedance")))
    rig.sent.clear()
    rig.run(0.5, lambda s: (targets, stiff, _weights("cartesian_impedance")))
    assert _max_step(rig.sent) < 0.5 * RATE_STEP  # the filter, not the rate limiter, smooths it


def test_hard_switch_mode_uses_only_the_argmax_expert():
    rig = Rig(ArmScene(REACH), MetaControllerConfig(hard_switch=True))
    rig.run(0.1, lambda s: (rig.start, ExpertProfiles(), [0.3, 0.5, 0.2, 0.0]))
    np.testing.assert_array_equal(rig.mc.weights, [0, 1, 0, 0])


# -- safety ------------------------------------------------------------------------------------


def test_bumpless_start_reproduces_the_current_torque():
    sim = Simulation(ArmScene(REACH))
    robot = SimRobot(sim)
    for _ in range(500):  # the simulator's own PD hold is applying torques now
        sim.step()
    state = robot.read()
    mc = MetaController(RobotModel(sim.model))
    first = mc.step(state)
    assert np.abs(first.tau_ff - state.tau).max() <= RATE_STEP + 1e-9
    p0 = sim.data.site("right_palm").xpos.copy()
    for _ in range(250):
        robot.write(mc.step(robot.read()))
        robot.step()
    assert np.linalg.norm(sim.data.site("right_palm").xpos - p0) < 0.01


def test_watchdog_falls_back_to_damping_and_resumes_without_a_jump():
    rig = Rig(ArmScene(REACH))
    rig.run(0.3, lambda s: (rig.start, ExpertProfiles(), _weights("cartesian_impedance")))
    assert rig.mc.status.mode == "active"
    rig.run(0.6)  # the command stream stops
    assert rig.mc.status.mode == "damping: watchdog"
    cmd = rig.mc.step(rig.robot.read())
    assert np.all(cmd.kp == 0) and np.allclose(cmd.kd, 8.0)
    rig.sent.clear()
    rig.run(0.3, lambda s: (rig.start, ExpertProfiles(), _weights("cartesian_impedance")))
    assert rig.mc.status.mode == "active"
    assert _max_step(rig.sent) <= RATE_STEP + 1e-9


def test_damping_of_a_fast_swing_never_commands_more_than_the_torque_limits():
    """The position expert swings the waist 1.5 rad (the upper body reaches ~20 rad/s on the
    simulator), then the command stream stops mid-swing: on every damping tick the command's
    own torque, tau_ff + kp (q_d - q) + kd (dq_d - dq) at the state it was computed from, stays
    within each motor's limit (a fixed kd of 8 asks the wrists for ~20 times theirs), and the
    damping still brings the upper body to rest."""
    rig = Rig(ArmScene(REACH))
    q_d = rig.start.q_d.copy()
    q_d[UPPER_BODY_JOINTS.index("waist_yaw_joint")] += 1.5
    swing = dataclasses.replace(rig.start, q_d=q_d)
    worst, fastest, modes = 0.0, 0.0, set()
    for k in range(int(1.5 / rig.sim.control_dt)):
        state = rig.robot.read()
        if k < 150:  # 0.3 s of commands, then none
            rig.mc.set_command(swing, ExpertProfiles(), _weights("position"))
        cmd = rig.mc.step(state)
        tau = cmd.tau_ff + cmd.kp * (cmd.q_d - state.q) + cmd.kd * (cmd.dq_d - state.dq)
        if rig.mc.status.mode == "damping: watchdog":
            modes.add(rig.mc.status.mode)
            worst = max(worst, float((np.abs(tau) / LIMITS).max()))
            fastest = max(fastest, float(np.abs(state.dq).max()))
        rig.robot.write(cmd)
        rig.robot.step()
    assert modes and fastest > 5.0, fastest  # the fallback met a fast swing
    assert worst <= 1.0 + 1e-9, f"a damping command asked for {worst:.2f} times a motor's limit"
    assert np.abs(rig.robot.read().dq).max() < 0.5  # at rest


def test_estop_holds_damping_until_released():
    rig = Rig(ArmScene(REACH))
    command = lambda s: (rig.start, ExpertProfiles(), _weights("position"))  # noqa: E731
    rig.mc.estop()
    rig.run(0.2, command)
    assert rig.mc.status.mode == "damping: e-stop"
    rig.mc.release()
    rig.run(0.1, command)
    assert rig.mc.status.mode == "active"


def _hand_built_state(rng: np.random.Generator, *, nan: bool = False) -> RobotState:
    q = rng.uniform(-0.5, 0.5, N)
    dq = rng.uniform(-1, 1, N)
    tau = rng.uniform(-1, 1, N) * LIMITS * 0.3
    if nan:
        q[rng.integers(N)] = np.nan
    quat = np.array([1.0, 0.0, 0.0, 0.0])
    return RobotState(0.0, UPPER_BODY_JOINTS, q, dq, tau, quat, np.zeros(3), np.array([0, 0, 9.81]), np.full(N, 30.0))


def test_the_controller_runs_from_a_hand_built_state_without_any_simulator():
    """No MjData anywhere: a RobotState made by hand and the robot-side model suffice."""
    model = RobotModel(build_g1_spec().compile())
    mc = MetaController(model)
    rng = np.random.default_rng(0)
    state = _hand_built_state(rng)
    cmd = mc.step(state)
    assert isinstance(cmd, MotorCommand) and np.isfinite(cmd.tau_ff).all()
    assert np.abs(cmd.tau_ff - state.tau).max() <= RATE_STEP + 1e-9


_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.floats(-1e6, 1e6))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    bad=_values,
    where=st.sampled_from(["q_d", "palm", "stiffness", "force", "weights", "state"]),
    raw_weights=st.lists(st.floats(-2, 2), min_size=4, max_size=4),
)
def test_fuzzed_targets_profiles_and_weights_never_yield_an_unsafe_torque(seed, bad, where, raw_weights):
    rng = np.random.default_rng(seed)
    mc = MetaController(_FUZZ_MODEL)
    state = _hand_built_state(rng)
    last = mc.step(state).tau_ff
    targets = ControlTargets(state.q + rng.normal(0, 0.3, N))
    profiles = ExpertProfiles()
    weights = np.abs(raw_weights)
    weights = weights / weights.sum() if weights.sum() > 0 else np.array([1.0, 0, 0, 0])
    try:
        if where == "weights":
            w = weights.copy()
            w[rng.integers(4)] = bad
            mc.set_command(targets, profiles, w)
        else:
            mc.set_command(targets, profiles, weights)
    except ConfigError:
        pass  # refused with a typed error: the last valid command stays
    # Values that bypass validation (a buggy caller mutating arrays in place):
    if where == "q_d":
        targets.q_d[rng.integers(N)] = bad
    elif where == "palm":
        targets.palm_position[1, rng.integers(3)] = bad
    elif where == "stiffness":
        mc._gains.target[rng.integers(len(mc._gains.target))] = bad
    elif where == "force":
        mc._gains.views["hybrid"]["force"][1, 2] = bad
    for k in range(20):
        s = _hand_built_state(rng, nan=(where == "state" and k % 3 == 0))
        tau = mc.step(s).tau_ff
        assert np.isfinite(tau).all()
        assert (np.abs(tau) <= LIMITS + 1e-9).all()
        assert np.abs(tau - last).max() <= RATE_STEP + 1e-9
        last = tau


_FUZZ_MODEL = RobotModel(build_g1_spec().compile())


# -- validation ------------------------------------------------------------------------------


def test_weights_must_lie_on_the_simplex():
    np.testing.assert_allclose(check_weights([0.5, 0.5 + 1e-4, 0, -1e-5]).sum(), 1.0)
    for bad in ([0.5, 0.6, 0, 0], [1.2, -0.2, 0, 0], [1, 0, 0], [np.nan, 1, 0, 0]):
        with pytest.raises(ConfigError, match="weights"):
            check_weights(bad)


@pytest.mark.parametrize(
    "build,field",
    [
        (lambda: JointImpedanceProfile(stiffness=-np.ones(N)), "stiffness"),
        (lambda: PositionProfile(kd=np.full(N, np.inf)), "kd"),
        (lambda: CartesianImpedanceProfile(damping=-np.ones((2, 6))), "damping"),
        (lambda: PositionProfile.from_joints(kp={"left_pinky_joint": 3.0}), "unknown joint 'left_pinky_joint'"),
        (lambda: HybridForcePositionProfile.pressing("right", [0, 0, 2.0], 10.0), "unit"),
        (lambda: HybridForcePositionProfile(task_frame=np.tile(np.diag([1, 1, 2.0]), (2, 1, 1))), "task_frame"),
        (lambda: HybridForcePositionProfile(force_selection=np.full((2, 3), 0.5)), "force_selection"),
        (lambda: HybridForcePositionProfile(joint_damping=-np.ones(7)), "joint_damping"),
        (lambda: HybridForcePositionProfile(joint_damping=np.full(7, np.nan)), "joint_damping"),
        (lambda: CartesianImpedanceProfile(joint_damping=-np.ones(7)), "joint_damping"),
    ],
)
def test_out_of_range_profiles_name_the_bad_field(build, field):
    with pytest.raises(ConfigError, match=field):
        build()


def test_the_controller_package_does_not_import_the_simulator():
    import subprocess
    import sys

    code = (
        "import sys, hmc_app.control, hmc_app.robot; "
        "bad = [m for m in sys.modules if m.startswith('hmc_app.sim')]; print(bad); assert not bad"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


# -- the compiled tick against the pinocchio model -------------------------------------------


def test_compiled_rigid_body_terms_match_the_pinocchio_model():
    """The tick's own pass over the kinematic tree gives what pinocchio gives: palm poses and
    Jacobians, gravity torque (IMU-rotated gravity), M dq and C^T dq."""
    from hmc_app.control.hand_kinematics import ARM_INDEX
    from hmc_app.control.rigid_body import (
        RigidBodyTerms,
        frame_pose_jacobian,
        frame_support,
        gravity_in_pelvis,
    )

    model = RobotModel(build_g1_spec().compile())
    tree = model.kinematic_tree(("left_palm", "right_palm"))
    w = RigidBodyTerms(tree)
    support = frame_support(tree, ARM_INDEX)
    assert support.all()  # every arm joint moves its palm
    rng = np.random.default_rng(7)
    for k in range(6):
        q, dq = rng.uniform(-1.5, 1.5, N), rng.uniform(-3, 3, N)
        quat = np.array([1.0, 0, 0, 0]) if k == 0 else rng.normal(size=4) * (1.0 if k < 5 else 1.3)  # last: not unit
        model.update(q, dq, quat)
        gravity_in_pelvis(quat, w.gravity_vector)
        w.compute(tree, q, dq)  # a fixed pelvis, as pinocchio's model
        np.testing.assert_allclose(w.gravity, model.gravity_torques(), rtol=0, atol=1e-10)
        np.testing.assert_allclose(w.momentum_gen, model.mass_matrix() @ dq, rtol=0, atol=1e-10)
        ctdq = model.coriolis_matrix().T @ dq
        assert np.abs(ctdq).max() > 0.1
        np.testing.assert_allclose(w.coriolis_t_dq, ctdq, rtol=0, atol=1e-10)
        for h, palm in enumerate(("left_palm", "right_palm")):
            p, r, jac = np.zeros(3), np.zeros((3, 3)), np.zeros((6, 7))
            frame_pose_jacobian(
                tree.frame_joint[h],
                tree.frame_rotation[h],
                tree.frame_translation[h],
                ARM_INDEX[h],
                support[h],
                w.rotation,
                w.origin,
                w.world_axis,
                p,
                r,
                jac,
            )
            p_ref, r_ref = model.frame_pose(palm)
            np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(r, r_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(jac, model.frame_jacobian(palm)[:, ARM_INDEX[h]], rtol=0, atol=1e-12)


def test_the_momentum_terms_of_a_turning_pelvis_match_mujocos_floating_base():
    """With the pelvis turning at w (its free joint's angular velocity), the compiled terms'
    momentum_gen equals the joint rows of MuJoCo's M(q) qvel, and coriolis_t_dq equals
    dT/dq (T the kinetic energy 1/2 qvel^T M qvel, by central differences), for the full
    floating-base robot: the observer's terms when the base rocks."""
    from hmc_app.control.rigid_body import RigidBodyTerms

    m = build_g1_spec().compile()
    d = mujoco.MjData(m)
    model = RobotModel(m)
    tree = model.kinematic_tree(("left_palm", "right_palm"))
    w = RigidBodyTerms(tree)
    dofs = np.array([m.joint(j).dofadr[0] for j in UPPER_BODY_JOINTS])
    qpos_adr = np.array([m.joint(j).qposadr[0] for j in UPPER_BODY_JOINTS])
    rng = np.random.default_rng(3)

    def kinetic_energy(qpos, qvel):
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        out = np.zeros(m.nv)
        mujoco.mj_mulM(m, d, out, qvel)
        return 0.5 * qvel @ out, out

    for _ in range(3):
        q, dq, root_w = rng.uniform(-1.0, 1.0, N), rng.uniform(-2, 2, N), rng.uniform(-1.5, 1.5, 3)
        qpos, qvel = np.zeros(m.nq), np.zeros(m.nv)
        qpos[3] = 1.0  # the pelvis at the origin, unrotated: its frame is the tree's
        qpos[qpos_adr], qvel[dofs], qvel[3:6] = q, dq, root_w
        _, mqvel = kinetic_energy(qpos, qvel)
        w.gravity_vector[:] = [0.0, 0.0, -9.81]
        w.compute(tree, q, dq, root_w)
        model.update(q, dq)
        assert np.abs(mqvel[dofs] - model.mass_matrix() @ dq).max() > 0.1  # the pelvis's turn counts
        np.testing.assert_allclose(w.momentum_gen, mqvel[dofs], rtol=0, atol=1e-9)
        h, dt_dq = 1e-6, np.zeros(N)
        for i, adr in enumerate(qpos_adr):
            plus, minus = qpos.copy(), qpos.copy()
            plus[adr] += h
            minus[adr] -= h
            dt_dq[i] = (kinetic_energy(plus, qvel)[0] - kinetic_energy(minus, qvel)[0]) / (2 * h)
        assert np.abs(dt_dq[:3]).max() > 0.05  # the waist's row, zero on a fixed pelvis, is not here
        np.testing.assert_allclose(w.coriolis_t_dq, dt_dq, rtol=0, atol=1e-6)


def test_a_base_that_drives_back_and_stops_is_not_read_as_contact():
    """The whole-body stand-in drives the base back at 0.4 m/s and stops; the pelvis
    accelerates and rocks (0.5 rad/s of pitch rate). Nothing touches the hands (the
    simulator's hand contact force is zero throughout), so the estimate should stay near
    zero: without the gyro and accelerometer terms its 90th percentile is 10-14 N. With them
    what is left grows with the observer's bandwidth (90th percentile 1.6 N at K_o = 40 1/s,
    2.9 N at the default 80), the price of reading a hooked pull without lag."""
    from hmc_app.session import ControlSession

    sim = Simulation("open_drawer", seed=0)
    session = ControlSession(sim)
    hold, wb = session.hold_command(), sim.task.initial_whole_body()
    estimates = []
    for vx, seconds in ((0.0, 0.3), (-0.4, 1.0), (0.0, 1.0)):
        command = dataclasses.replace(hold, whole_body=dataclasses.replace(wb, vx=vx))
        for k in range(round(seconds / sim.control_dt)):
            if k % 10 == 0:
                session.command(command)
            rec = session.step()
            assert not rec.palm_force_truth.any()
            estimates.append(np.linalg.norm(rec.palm_wrench_estimate[:, :3], axis=1).max())
    assert sim.data.qpos[0] < -0.3  # the base did move back
    estimates = np.array(estimates)
    assert np.median(estimates) < 0.5 and np.percentile(estimates, 90) < 3.5, np.percentile(estimates, [50, 90])


def test_the_tick_matches_the_pinocchio_path_tick_by_tick():
    """Closed loop with a push on the right palm: every tick, the controller's palm terms,
    observer residual, palm wrenches and the joint-space and Cartesian expert torques equal
    those of `HandKinematics.update` / `MomentumObserver.update` on a pinocchio `RobotModel`."""
    from hmc_app.control.cartesian_impedance import cartesian_impedance_torque
    from hmc_app.control.force_estimator import MomentumObserver, palm_wrenches
    from hmc_app.control.hand_kinematics import ARM_START, HandKinematics
    from hmc_app.control.joint_impedance import joint_impedance_torque
    from hmc_app.control.position_controller import position_torque

    rig = Rig(ArmScene(REACH), MetaControllerConfig(palm_wrench_solve="arm"))  # the solve with a pinocchio path
    ref_model = RobotModel(rig.sim.model)
    ref_hands, ref_obs = HandKinematics(), MomentumObserver(N)
    mc = rig.mc
    # Restart the controller so the reference observer starts on the same tick.
    mc.reset()
    weights = np.array([0.2, 0.3, 0.3, 0.2])
    push = rig.push_palm(np.array([5.0, -8.0, 12.0]))
    for k in range(300):
        # The pinocchio path's model has a fixed pelvis: the pelvis's turn (the gyro), which
        # only the compiled terms take, is left out here and checked against MuJoCo above.
        state = dataclasses.replace(rig.robot.read(), imu_gyro=np.zeros(3))
        if k > 0:
            assert mc._targets is not None
            mc.set_command(mc._targets, ExpertProfiles(), weights)
        if k == 100:
            push(rig.sim)
        cmd = mc.step(state)
        rig.robot.write(cmd)
        rig.robot.step()
        t = mc._targets
        assert t is not None
        ref_model.update(state.q, state.dq, state.imu_quat)
        ref_hands.update(ref_model, state.dq, t.palm_position, t.palm_rotation)
        ref_obs.update(ref_model, state.dq, state.tau, mc.dt, state.imu_acc)
        for name in ("position", "rotation", "jacobian", "twist", "jt_pinv", "nullspace", "error"):
            np.testing.assert_allclose(
                getattr(mc.hands, name), getattr(ref_hands, name), rtol=0, atol=1e-9, err_msg=name
            )
        np.testing.assert_allclose(mc.observer.residual, ref_obs.residual, rtol=0, atol=1e-8)
        np.testing.assert_allclose(mc.palm_wrench, palm_wrenches(ref_obs.residual, ref_hands), rtol=0, atol=1e-7)
        g = mc._gains.views
        tau_g = ref_model.gravity_torques()
        ref = np.zeros((3, N))
        position_torque(ref[0], state.q, state.dq, t.q_d, t.dq_d, g["position"]["kp"], g["position"]["kd"])
        joint_impedance_torque(
            ref[1],
            state.q,
            state.dq,
            t.q_d,
            t.dq_d,
            tau_g,
            g["joint_impedance"]["stiffness"],
            g["joint_impedance"]["damping"],
        )
        ca = g["cartesian_impedance"]
        cartesian_impedance_torque(
            ref[2],
            state.q,
            state.dq,
            t.q_d,
            t.palm_velocity,
            tau_g,
            ref_hands.jacobian,
            ref_hands.twist,
            ref_hands.nullspace,
            ref_hands.error,
            ARM_START,
            ca["stiffness"],
            ca["damping"],
            ca["nullspace_stiffness"],
            ca["nullspace_damping"],
            ca["joint_damping"],
            ca["waist_stiffness"],
            ca["waist_damping"],
            np.zeros((2, 7)),
        )
        np.testing.assert_allclose(mc.expert_torques[:3], ref, rtol=0, atol=1e-8)
    assert np.linalg.norm(mc.palm_wrench[1, :3]) > 5.0  # the push was seen


def test_changing_the_observer_gain_under_a_push_does_not_jump_the_estimate():
    """A 15 N push held on the right palm, read at K_o = 40 1/s; the gain is set to 80 1/s
    in mid-push (as the page does when a policy of another gain takes over): the estimate
    carries over (a plain change of K_o would scale it by 2 on that tick) and stays on the
    push."""
    rig = Rig(ArmScene(REACH), dataclasses.replace(MetaControllerConfig(), observer_gain=40.0))
    profiles = ExpertProfiles(joint_impedance=JointImpedanceProfile.from_joints())
    command = lambda s: (rig.start, profiles, _weights("joint_impedance"))  # noqa: E731
    push = rig.push_palm(np.array([0.0, 0.0, 15.0]))
    rig.run(1.0, command, push)
    before = rig.mc.palm_wrench[1, :3].copy()
    rig.mc.set_estimate(dataclasses.replace(rig.mc.config.estimate, observer_gain=80.0))
    rig.run(rig.sim.control_dt, command, push)
    after = rig.mc.palm_wrench[1, :3].copy()
    rig.run(0.5, command, push)
    assert rig.mc.observer.gain == 80.0 and rig.mc.config.observer_gain == 80.0
    assert np.linalg.norm(before) > 12.0, before
    assert np.linalg.norm(after - before) < 0.02 * np.linalg.norm(before), (before, after)
    np.testing.assert_allclose(rig.mc.palm_wrench[1, :3], before, atol=0.1 * float(np.linalg.norm(before)))
