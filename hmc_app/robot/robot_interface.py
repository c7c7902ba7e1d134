"""What a real G1 gives a controller, and what it takes: `RobotState` and `MotorCommand`.

The command follows the Unitree SDK2 low-level law, per motor, evaluated by the motor
driver: ``tau = kp (q_d - q) + kd (dq_d - dq) + tau_ff``, clamped to the motor's torque
limit. Controllers that compute torques send them as `tau_ff` with ``kp = kd = 0``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from hmc_app.errors import CommandError
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS

__all__ = ["RobotState", "MotorCommand", "RobotInterface"]


@dataclass(frozen=True)
class RobotState:
    """One reading of the robot, as SDK2's LowState reports it.

    time: [s] since the episode began. q, dq, tau: joint angle [rad], velocity [rad/s] and
    the torque actually applied after clamping [N m], for `joints`. imu_quat: pelvis
    orientation (w, x, y, z) in a gravity-aligned frame; imu_gyro: pelvis angular velocity
    in the pelvis frame [rad/s]; imu_acc: the pelvis accelerometer's specific force a - g in
    the pelvis frame [m/s^2], (0, 0, 9.81) standing still and upright. motor_temperature: winding temperature per joint [deg C].
    rgb: head-camera image (H, W, 3) uint8 when asked for, else None; rgb_time: [s] the
    time of the tick the image shows (a camera's capture time: earlier than `time` when
    the frame arrived after its latency), None without an image.
    """

    time: float
    joints: tuple[str, ...]
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    imu_quat: np.ndarray
    imu_gyro: np.ndarray
    imu_acc: np.ndarray
    motor_temperature: np.ndarray
    rgb: np.ndarray | None = None
    rgb_time: float | None = None


@dataclass(frozen=True)
class MotorCommand:
    """Per-joint command (q_d [rad], dq_d [rad/s], kp [N m/rad], kd [N m s/rad], tau_ff [N m])
    for `joints` (default: the 17 upper-body joints, waist first)."""

    q_d: np.ndarray
    dq_d: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff: np.ndarray
    joints: tuple[str, ...] = field(default=UPPER_BODY_JOINTS)

    def __post_init__(self) -> None:
        n = len(self.joints)
        try:
            stacked = np.array([self.q_d, self.dq_d, self.kp, self.kd, self.tau_ff], dtype=float)
        except ValueError:
            stacked = None
        if stacked is None or stacked.shape != (5, n):
            shapes = {k: np.shape(getattr(self, k)) for k in ("q_d", "dq_d", "kp", "kd", "tau_ff")}
            raise CommandError(f"MotorCommand fields must each have shape ({n},); got {shapes}")
        if not np.isfinite(stacked).all():
            row, col = np.argwhere(~np.isfinite(stacked))[0]
            name = ("q_d", "dq_d", "kp", "kd", "tau_ff")[row]
            raise CommandError(f"MotorCommand.{name} is not finite at {self.joints[col]}")
        if (stacked[2:4] < 0).any():
            row, col = np.argwhere(stacked[2:4] < 0)[0]
            raise CommandError(f"MotorCommand.{('kp', 'kd')[row]} is negative at {self.joints[col]}")
        for i, name in enumerate(("q_d", "dq_d", "kp", "kd", "tau_ff")):
            object.__setattr__(self, name, stacked[i])
        object.__setattr__(self, "packed", stacked)

    #: The five fields as rows of one (5, n) array; the fields are views of it.
    packed: np.ndarray = field(init=False, repr=False, compare=False)

    @classmethod
    def hold(
        cls,
        q_d: np.ndarray,
        *,
        kp: np.ndarray | float,
        kd: np.ndarray | float,
        joints: tuple[str, ...] = UPPER_BODY_JOINTS,
    ) -> MotorCommand:
        """A PD hold at `q_d` with zero velocity target and no feed-forward."""
        n = len(joints)
        return cls(
            np.asarray(q_d, dtype=float),
            np.zeros(n),
            np.broadcast_to(kp, (n,)).astype(float),
            np.broadcast_to(kd, (n,)).astype(float),
            np.zeros(n),
            joints,
        )

    @classmethod
    def torque(cls, tau_ff: np.ndarray, *, joints: tuple[str, ...] = UPPER_BODY_JOINTS) -> MotorCommand:
        """A pure feed-forward torque command (kp = kd = 0)."""
        tau = np.asarray(tau_ff, dtype=float)
        n = len(joints)
        if tau.shape != (n,):
            raise CommandError(f"MotorCommand.tau_ff has shape {tau.shape}, expected ({n},)")
        if not np.isfinite(tau).all():
            raise CommandError(f"MotorCommand.tau_ff is not finite at {joints[int(np.argmin(np.isfinite(tau)))]}")
        # Built directly: the other rows are zeros, so only tau_ff needs checking.
        packed = np.zeros((5, n))
        packed[4] = tau
        cmd = object.__new__(cls)
        for i, name in enumerate(("q_d", "dq_d", "kp", "kd", "tau_ff")):
            object.__setattr__(cmd, name, packed[i])
        object.__setattr__(cmd, "joints", joints)
        object.__setattr__(cmd, "packed", packed)
        return cmd


class RobotInterface(ABC):
    """A robot that can be read and commanded at the control rate: the simulator today,
    a real G1 through Unitree SDK2 later."""

    #: Control period in [s] (SDK2 low level: 500 Hz).
    control_dt: float = 0.002

    @abstractmethod
    def read(self, *, camera: bool = False) -> RobotState:
        """The latest state; `camera=True` adds the head-camera RGB image."""

    @abstractmethod
    def write(self, command: MotorCommand) -> None:
        """Send a command. A rejected command raises `CommandError` and the last valid
        command stays in force."""

    def close(self) -> None:
        """Release what reading the robot holds (the simulator's head-camera renderer); call
        it from the thread that read the camera, which owns the OpenGL context. Reading
        again afterwards opens them anew."""
