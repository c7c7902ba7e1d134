"""Stand-in for the whole-body controller (the paper runs AMO, an RL policy, under the arms).

Same command interface as such a controller: base velocity (vx, vy, yaw rate) in the
pelvis heading frame, base (pelvis) height, and waist roll/pitch/yaw. How it acts:

* Pelvis: a mocap body `pelvis_target` is moved by the commands (velocity integrated in
  the heading frame, height rate-limited to `height_rate`) and pulls the pelvis through a
  soft weld constraint (MuJoCo solref time constant `weld_timeconst`, critically damped).
  This is the "soft constraint": the pelvis lags a disturbance by millimetres rather than
  being pinned, and holds the robot upright while the arms push and pull.
* Legs: PD (SDK2 law) to a posture that keeps each foot flat under its hip at the
  commanded height, from a table of leg inverse-kinematics solutions computed once at
  start-up over the height range. The stand-in does not step: when the base moves, the
  feet slide with it.
* Waist: the waist joints belong to the upper body (they are commanded through
  `RobotInterface` with the arms); `waist_joint_targets` turns the waist rpy command into
  the waist joints' targets for whoever builds that command.

A learned whole-body policy can replace this class: it needs only `WholeBodyCommand` in
and leg motor commands plus a base pose out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from hmc_app.errors import ConfigError
from hmc_app.geometry import yaw_quaternion_wxyz
from hmc_app.robot.g1_constants import LEG_JOINTS

__all__ = ["WholeBodyCommand", "WholeBodyStandIn", "waist_joint_targets", "BASE_HEIGHT_RANGE"]

#: Pelvis heights the stand-in can hold, [m].
BASE_HEIGHT_RANGE = (0.50, 0.78)
_MAX_LINEAR = 0.5  # [m/s]
_MAX_YAW_RATE = 1.0  # [rad/s]
_WAIST_LIMIT = 0.52  # [rad], the waist roll/pitch joint range
_SOLE_BELOW_ANKLE = 0.035
_CROUCH_FOOT_FORWARD = (
    0.35  # [m] of foot advance per [m] of crouch  # [m], lowest point of the foot capsules below the ankle-roll frame
)


@dataclass(frozen=True)
class WholeBodyCommand:
    """vx, vy [m/s] and yaw_rate [rad/s] in the pelvis heading frame; base_height: pelvis
    height above the floor [m]; waist_roll, waist_pitch, waist_yaw [rad] (pitch > 0 leans
    forward)."""

    vx: float = 0.0
    vy: float = 0.0
    yaw_rate: float = 0.0
    base_height: float = 0.76
    waist_roll: float = 0.0
    waist_pitch: float = 0.0
    waist_yaw: float = 0.0

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not np.isfinite(value):
                raise ConfigError(f"WholeBodyCommand.{name} is not finite")
        lo, hi = BASE_HEIGHT_RANGE
        if not lo <= self.base_height <= hi:
            raise ConfigError(f"WholeBodyCommand.base_height={self.base_height} outside [{lo}, {hi}] m")
        for name in ("vx", "vy"):
            if abs(getattr(self, name)) > _MAX_LINEAR:
                raise ConfigError(f"WholeBodyCommand.{name} beyond +/-{_MAX_LINEAR} m/s")
        if abs(self.yaw_rate) > _MAX_YAW_RATE:
            raise ConfigError(f"WholeBodyCommand.yaw_rate beyond +/-{_MAX_YAW_RATE} rad/s")
        for name in ("waist_roll", "waist_pitch"):
            if abs(getattr(self, name)) > _WAIST_LIMIT:
                raise ConfigError(f"WholeBodyCommand.{name} beyond +/-{_WAIST_LIMIT} rad")
        if abs(self.waist_yaw) > 2.6:
            raise ConfigError("WholeBodyCommand.waist_yaw beyond +/-2.6 rad")


def waist_joint_targets(cmd: WholeBodyCommand) -> np.ndarray:
    """Waist joint targets [rad] in `WAIST_JOINTS` order (yaw, roll, pitch)."""
    return np.array([cmd.waist_yaw, cmd.waist_roll, cmd.waist_pitch])


#: Leg posture tables already solved, by `_leg_chain_key`: every scene (a new episode, a
#: page reset) builds a stand-in, and the table depends on the legs alone.
_LEG_TABLES: dict[bytes, np.ndarray] = {}


def _leg_chain_key(model: mujoco.MjModel, heights: np.ndarray) -> bytes:
    """What the leg table depends on: the pelvis-to-foot bodies' placements and the leg
    joints' axes, positions and ranges (as stored in `model`), and the heights solved for."""
    joints = [model.joint(j).id for j in LEG_JOINTS]
    bodies = sorted({int(model.jnt_bodyid[j]) for j in joints} | {model.body("pelvis").id})
    parts = [
        model.body_pos[bodies],
        model.body_quat[bodies],
        model.body_parentid[bodies],
        model.jnt_axis[joints],
        model.jnt_pos[joints],
        model.jnt_range[joints],
        np.asarray(heights, dtype=float),
    ]
    return b"".join(np.ascontiguousarray(a).tobytes() for a in parts)


class WholeBodyStandIn:
    """Turns `WholeBodyCommand`s into a pelvis target pose and leg PD commands.

    kp_leg, kd_leg: leg gains [N m/rad], [N m s/rad] in `LEG_JOINTS` order.
    height_rate: largest pelvis height rate [m/s]. weld_timeconst: [s].
    """

    weld_timeconst = 0.05
    height_rate = 0.25

    def __init__(self, model: mujoco.MjModel) -> None:
        self._leg_qadr = np.array([model.joint(j).qposadr[0] for j in LEG_JOINTS])
        per_leg_kp = np.array([200.0, 200.0, 120.0, 250.0, 60.0, 40.0])
        per_leg_kd = np.array([6.0, 6.0, 4.0, 8.0, 2.0, 1.5])
        self.kp_leg = np.tile(per_leg_kp, 2)
        self.kd_leg = np.tile(per_leg_kd, 2)
        self._heights = np.linspace(BASE_HEIGHT_RANGE[0], BASE_HEIGHT_RANGE[1], 15)
        key = _leg_chain_key(model, self._heights)
        if key not in _LEG_TABLES:  # the same legs give the same table: solved once per process
            _LEG_TABLES[key] = self._solve_leg_table(model)
        self._postures = _LEG_TABLES[key].copy()
        self.reset(WholeBodyCommand())

    # -- leg inverse kinematics, once ----------------------------------------------------
    def _solve_leg_table(self, model: mujoco.MjModel) -> np.ndarray:
        data = mujoco.MjData(model)
        data.qpos[:] = model.qpos0
        data.qpos[0:7] = [0, 0, 0, 1, 0, 0, 0]
        feet = [model.body(f"{s}_ankle_roll_link").id for s in ("left", "right")]
        home = np.tile([-0.1, 0.0, 0.0, 0.3, -0.2, 0.0], 2)
        data.qpos[self._leg_qadr] = home
        mujoco.mj_kinematics(model, data)
        foot_xy = [data.xpos[f, :2].copy() for f in feet]
        lo = model.jnt_range[[model.joint(j).id for j in LEG_JOINTS], 0]
        hi = model.jnt_range[[model.joint(j).id for j in LEG_JOINTS], 1]
        dofs = np.array([model.joint(j).dofadr[0] for j in LEG_JOINTS])
        q = home.copy()
        table = np.zeros((len(self._heights), len(LEG_JOINTS)))
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        for k, h in enumerate(self._heights[::-1]):  # from standing down, warm-started
            for _ in range(60):
                data.qpos[self._leg_qadr] = q
                mujoco.mj_kinematics(model, data)
                mujoco.mj_comPos(model, data)
                dq = np.zeros_like(q)
                worst = 0.0
                for leg, (foot, xy) in enumerate(zip(feet, foot_xy)):
                    # Lower stances put the feet a little forward so the ankle stays in range.
                    forward = _CROUCH_FOOT_FORWARD * max(0.0, BASE_HEIGHT_RANGE[1] - h)
                    target = np.array([xy[0] + forward, xy[1], -(h - _SOLE_BELOW_ANKLE)])
                    err_p = target - data.xpos[foot]
                    rot = data.xmat[foot].reshape(3, 3)
                    err_r = 0.5 * (
                        np.cross(rot[:, 0], [1, 0, 0]) + np.cross(rot[:, 1], [0, 1, 0]) + np.cross(rot[:, 2], [0, 0, 1])
                    )
                    worst = max(worst, np.linalg.norm(err_p), np.linalg.norm(err_r))
                    mujoco.mj_jacBody(model, data, jacp, jacr, foot)
                    cols = dofs[6 * leg : 6 * leg + 6]
                    jac = np.vstack([jacp[:, cols], jacr[:, cols]])
                    err = np.concatenate([err_p, err_r])
                    dq[6 * leg : 6 * leg + 6] = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err)
                step = np.linalg.norm(dq)
                if step > 0.2:
                    dq *= 0.2 / step
                q = np.clip(q + dq, lo, hi)
                if worst < 1e-6:
                    break
            table[len(self._heights) - 1 - k] = q
        return table

    def leg_posture(self, height: float) -> np.ndarray:
        """Leg joint targets [rad] (`LEG_JOINTS` order) that put the feet flat under the hips
        with the pelvis `height` [m] above the floor (linear interpolation in the table)."""
        return np.array(
            [np.interp(height, self._heights, self._postures[:, i]) for i in range(self._postures.shape[1])]
        )

    # -- running -----------------------------------------------------------------------
    def reset(self, cmd: WholeBodyCommand, *, xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0) -> None:
        """Start at a base pose with `cmd` in force and no height transient."""
        self.command = cmd
        self.xy = np.array(xy, dtype=float)
        self.yaw = float(yaw)
        self.height = cmd.base_height
        self._legs = self.leg_posture(self.height)

    def set_command(self, cmd: WholeBodyCommand) -> None:
        self.command = cmd

    def step(self, dt: float) -> bool:
        """Advance the pelvis target by `dt` [s] under the current command; True when the
        target moved."""
        c = self.command
        moved = False
        if c.vx or c.vy or c.yaw_rate:
            moved = True
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            self.xy[0] += dt * (cy * c.vx - sy * c.vy)
            self.xy[1] += dt * (sy * c.vx + cy * c.vy)
            self.yaw += dt * c.yaw_rate
        limit = self.height_rate * dt
        dh = min(max(c.base_height - self.height, -limit), limit)
        if dh != 0.0:
            moved = True
            self.height += dh
            self._legs = self.leg_posture(self.height)
        return moved

    def pelvis_target(self) -> tuple[np.ndarray, np.ndarray]:
        """Target pelvis position [m] and orientation (w, x, y, z) in the world."""
        return np.array([self.xy[0], self.xy[1], self.height]), yaw_quaternion_wxyz(self.yaw)

    def leg_targets(self) -> np.ndarray:
        """Leg joint position targets [rad] for the current pelvis height."""
        return self._legs
