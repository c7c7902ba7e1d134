"""The simulator loop: owns MjModel/MjData, the whole-body stand-in, motor heating and a task.

Only this module writes MjData. One `step()` is one 500 Hz control tick (one 2 ms physics
step): the latest upper-body `MotorCommand` and the stand-in's leg commands are loaded into
the SDK2-law actuators, task forces are applied, physics advances, motors heat, the task
updates, and the state is checked for divergence.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike

from hmc_app.errors import CommandError, SimulationInstabilityError
from hmc_app.robot.g1_constants import (
    ALL_JOINTS,
    DEFAULT_HOLD_KD,
    DEFAULT_HOLD_KP,
    HOME_QPOS,
    LEG_JOINTS,
    UPPER_BODY_JOINTS,
    torque_limits,
)
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.robot.robot_xml import load_robot_spec
from hmc_app.sim.contacts import ContactTable
from hmc_app.sim.motor_thermal import MotorThermalModel
from hmc_app.sim.scene import PELVIS_TARGET, build_scene
from hmc_app.sim.tasks import make_task
from hmc_app.sim.tasks.task import JointValues, Task, TaskContext, TaskStatus
from hmc_app.sim.whole_body import WholeBodyCommand, WholeBodyStandIn

__all__ = ["Simulation", "DEFAULT_HOLD_KP", "DEFAULT_HOLD_KD", "CONTROL_DT"]

CONTROL_DT = 0.002


_WARNINGS = (
    (mujoco.mjtWarning.mjWARN_BADQACC, "bad acceleration (physics diverged)"),
    (mujoco.mjtWarning.mjWARN_BADQPOS, "bad position"),
    (mujoco.mjtWarning.mjWARN_BADQVEL, "bad velocity"),
    (mujoco.mjtWarning.mjWARN_BADCTRL, "bad control"),
)


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    """Body ids of `root` and all its descendants."""
    out = {root}
    for b in range(root + 1, model.nbody):
        if model.body_parentid[b] in out:
            out.add(b)
    return out


def _as_slice(indices: list[int]) -> slice | np.ndarray:
    """A slice when the indices are contiguous (much cheaper to index with every tick)."""
    arr = np.asarray(indices)
    if len(arr) and (np.diff(arr) == 1).all():
        return slice(int(arr[0]), int(arr[-1]) + 1)
    return arr


@dataclass(frozen=True)
class _Index:
    act_upper: slice | np.ndarray
    act_legs: slice | np.ndarray
    qpos_upper: slice | np.ndarray
    dof_upper: slice | np.ndarray


class Simulation:
    """A G1 in a task scene.

    task: task name or a `Task`; variation, seed: as the task takes them; robot_xml: path to
    a G1 MJCF to use instead of the built-in description.
    """

    def __init__(
        self, task: str | Task = "wipe_table", *, variation: str = "seen", seed: int = 0, robot_xml: str | None = None
    ) -> None:
        self.task = make_task(task, variation=variation, seed=seed) if isinstance(task, str) else task
        robot_spec = load_robot_spec(robot_xml) if robot_xml else None
        self.spec = build_scene(self.task, robot_spec)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        act = {m.actuator(i).name: i for i in range(m.nu)}
        self._ix = _Index(
            act_upper=_as_slice([act[j] for j in UPPER_BODY_JOINTS]),
            act_legs=_as_slice([act[j] for j in LEG_JOINTS]),
            qpos_upper=_as_slice([m.joint(j).qposadr[0] for j in UPPER_BODY_JOINTS]),
            dof_upper=_as_slice([m.joint(j).dofadr[0] for j in UPPER_BODY_JOINTS]),
        )
        self._act_all = np.array([act[j] for j in ALL_JOINTS])
        self._act_in_order = m.nu == len(ALL_JOINTS) and bool((self._act_all == np.arange(m.nu)).all())
        self._mocap = m.body(PELVIS_TARGET).mocapid[0]
        robot_root = m.body("pelvis").id
        self._not_robot_geom = m.body_rootid[m.geom_bodyid] != robot_root
        hand_bodies = {side: _subtree(m, m.body(f"{side}_wrist_roll_link").id) for side in ("left", "right")}
        self._hand_geom_left = np.isin(m.geom_bodyid, list(hand_bodies["left"]))
        self._hand_geom_any = self._hand_geom_left | np.isin(m.geom_bodyid, list(hand_bodies["right"]))
        self._hand_of_geom = np.where(self._hand_geom_left, 0, 1)  # row of a hand geom's force: left 0, right 1
        self.whole_body = WholeBodyStandIn(m)
        self.thermal = MotorThermalModel(torque_limits(ALL_JOINTS))
        self.task.bind(m)
        #: The contacts of the current state, read once after each step, at reset and by
        #: `task_status` (which may follow a state posed by hand).
        self.contacts = ContactTable(m)
        self._context = TaskContext(
            0.0, JointValues(ALL_JOINTS, self.thermal.temperature), self.thermal.params.overheat, self.contacts
        )
        self.control_dt = CONTROL_DT
        self._substeps = max(1, int(round(CONTROL_DT / m.opt.timestep)))
        #: The physics step, mujoco.mj_step(model, data); `hmc bench pipeline` times it here.
        self.physics_step = mujoco.mj_step
        self.episode_end: str | None = None
        self.reset()

    # -- episode ---------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the task's initial state (the same scene: a new seed or variation needs a
        new Simulation, since the scene's geometry is compiled in)."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        cmd = self.task.initial_whole_body()
        self.whole_body.reset(cmd)
        pos, quat = self.whole_body.pelvis_target()
        d.qpos[0:3] = pos
        d.qpos[3:7] = quat
        arm = {**HOME_QPOS, **self.task.initial_arm_posture()}
        d.qpos[self._ix.qpos_upper] = [arm.get(j, 0.0) for j in UPPER_BODY_JOINTS]
        waist = [m.joint(j).qposadr[0] for j in UPPER_BODY_JOINTS[:3]]
        d.qpos[waist] = [cmd.waist_yaw, cmd.waist_roll, cmd.waist_pitch]
        d.qpos[[m.joint(j).qposadr[0] for j in LEG_JOINTS]] = self.whole_body.leg_targets()
        d.mocap_pos[self._mocap] = pos
        d.mocap_quat[self._mocap] = quat
        self.task.reset(m, d)
        mujoco.mj_forward(m, d)
        self.contacts.refresh(m, d)
        self.thermal.reset()
        self.episode_end = None
        self._outcome: TaskStatus | None = None
        self._warning_stats = [d.warning[int(w)] for w, _ in _WARNINGS]
        self._warn_counts = self._warning_counts()
        self._legs_height = None
        self.command = MotorCommand.hold(d.qpos[self._ix.qpos_upper].copy(), kp=DEFAULT_HOLD_KP, kd=DEFAULT_HOLD_KD)
        self._load_upper(self.command)

    @property
    def time(self) -> float:
        return float(self.data.time)

    # -- commands --------------------------------------------------------------------
    def set_upper_command(self, command: MotorCommand) -> None:
        """Take a validated upper-body command; a non-finite one raises `CommandError` and
        the previous command stays in force."""
        if command.joints != UPPER_BODY_JOINTS:
            raise CommandError("MotorCommand must name the 17 upper-body joints in UPPER_BODY_JOINTS order")
        if not np.isfinite(command.packed).all():
            raise CommandError("MotorCommand holds a non-finite value; the last valid command stays")
        self.command = command
        self._load_upper(command)

    def set_whole_body(self, command: WholeBodyCommand) -> None:
        self.whole_body.set_command(command)

    def apply_external_force(self, body: str, force: ArrayLike) -> None:
        """Push `body` with a force [N] (world frame, through its centre of mass), held on
        every step until changed; zeros remove it and `reset()` clears every push. A
        disturbance of the world, not a command: a real robot's joint torques would feel it
        and nothing would report it. Raises `CommandError` for an unknown body or a
        non-finite or wrongly shaped force (the previous push stays)."""
        f = np.asarray(force, dtype=float)
        if f.shape != (3,) or not np.isfinite(f).all():
            raise CommandError(f"an external force must be 3 finite numbers [N], got {force!r}")
        try:
            b = self.model.body(body).id
        except KeyError:
            raise CommandError(f"unknown body {body!r} for an external force") from None
        self.data.xfrc_applied[b, :3] = f

    def _load_upper(self, c: MotorCommand) -> None:
        m, d, a = self.model, self.data, self._ix.act_upper
        m.actuator_biasprm[a, 1] = -c.kp
        m.actuator_biasprm[a, 2] = -c.kd
        d.ctrl[a] = c.kp * c.q_d + c.kd * c.dq_d + c.tau_ff

    def _load_legs(self) -> None:
        m, d, a, wb = self.model, self.data, self._ix.act_legs, self.whole_body
        m.actuator_biasprm[a, 1] = -wb.kp_leg
        m.actuator_biasprm[a, 2] = -wb.kd_leg
        d.ctrl[a] = wb.kp_leg * wb.leg_targets()

    # -- stepping --------------------------------------------------------------------
    def step(self) -> None:
        """Advance one control tick. Raises `SimulationInstabilityError` (and records the
        reason in `episode_end`) if the physics diverged."""
        if self.episode_end is not None:
            raise SimulationInstabilityError(f"episode has ended: {self.episode_end}")
        m, d = self.model, self.data
        if self.whole_body.step(self.control_dt):
            pos, quat = self.whole_body.pelvis_target()
            d.mocap_pos[self._mocap] = pos
            d.mocap_quat[self._mocap] = quat
        if self._legs_height != self.whole_body.height:  # leg targets change only with height
            self._load_legs()
            self._legs_height = self.whole_body.height
        for _ in range(self._substeps):
            self.task.before_step(m, d)
            self.physics_step(m, d)
        self.contacts.refresh(m, d)
        self.thermal.step(d.actuator_force if self._act_in_order else d.actuator_force[self._act_all], self.control_dt)
        self._check_stability()
        self.task.after_step(m, d, self.context())

    def _warning_counts(self) -> list[int]:
        return [w.number for w in self._warning_stats]

    def _check_stability(self) -> None:
        counts = self._warning_counts()
        for (_, text), before, now in zip(_WARNINGS, self._warn_counts, counts):
            if now > before:
                self.episode_end = f"simulation unstable at t={self.time:.3f} s: MuJoCo warning, {text}"
                raise SimulationInstabilityError(self.episode_end)

    # -- reading ---------------------------------------------------------------------
    def context(self) -> TaskContext:
        self._context.time = self.time
        return self._context

    def task_status(self) -> TaskStatus:
        """The task's success/failure/stages now, with the time limit applied. The outcome
        latches: the first status with a success or a failure decides the episode, and
        later ones carry that success and failure (stages and metrics stay live), so a
        drawer pushed too hard after it opened, or a table wiped after a failure, does not
        change what happened. `reset()` clears it."""
        self.contacts.refresh(self.model, self.data)  # MjData may have been posed since the last step
        s = self.task.status(self.model, self.data, self.context())
        if self._outcome is not None:
            s = TaskStatus(self._outcome.success, self._outcome.failure, s.stages, s.metrics)
        elif s.success or s.failure is not None:
            self._outcome = s
        if not s.done and self.time >= self.task.time_limit:
            return TaskStatus(s.success, s.failure, s.stages, s.metrics, timed_out=True)
        return s

    def _hand_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The contact table's rows between a hand and the world: (rows, hand 0/1, +1 where
        the hand is the contact's geom2, else -1); the contact frame's normal points from
        geom1 to geom2, so the sign turns it into the hand."""
        rows, robot_geoms, signs = self.contacts.between(self._hand_geom_any, self._not_robot_geom)
        return rows, np.where(self._hand_geom_left[robot_geoms], 0, 1), signs

    def true_palm_forces(self) -> np.ndarray:
        """Ground truth, not available on a real robot: the total contact force [N] the
        environment applies to each hand (left, right), summed over the contacts of the
        bodies from the wrist-roll link outward, world frame (the contacts as of the last
        step, reset or `task_status`)."""
        return self.contacts.force_on(self._hand_geom_any, self._not_robot_geom, self._hand_of_geom, np.zeros((2, 3)))

    def palm_contact_normals(self) -> np.ndarray:
        """Ground truth, not available on a real robot: per hand (left, right), the unit
        contact normal [-] pointing into the hand, averaged over its contacts weighted by
        their normal force (world frame); zeros for a hand without contact force."""
        out = np.zeros((2, 3))
        rows, hands, signs = self._hand_contacts()
        if len(rows):
            t = self.contacts
            np.add.at(out, hands, (t.force[rows, 0] * signs)[:, None] * t.frame[rows, 0])
        norms = np.linalg.norm(out, axis=1, keepdims=True)
        return np.divide(out, norms, out=np.zeros_like(out), where=norms > 1e-9)

    def scene_qpos(self) -> np.ndarray:
        """Ground truth, not available on a real robot: a copy of the whole scene's joint state
        (MuJoCo qpos: the robot's floating base, its joints, the task objects' joints)."""
        return self.data.qpos.copy()

    def upper_qpos(self) -> np.ndarray:
        return self.data.qpos[self._ix.qpos_upper].copy()

    def upper_qvel(self) -> np.ndarray:
        return self.data.qvel[self._ix.dof_upper].copy()

    def upper_torque(self) -> np.ndarray:
        """Torques actually applied to the upper-body joints after clamping [N m]."""
        return self.data.actuator_force[self._ix.act_upper].copy()

    def upper_temperature(self) -> np.ndarray:
        t = self.thermal.temperature
        return t[len(LEG_JOINTS) :].copy()
