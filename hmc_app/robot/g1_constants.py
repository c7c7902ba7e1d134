"""Unitree G1 (29-DoF, rev 1.0) constants: joint order and groups, motor limits, postures.

Motor figures are Unitree's published motor specifications (torque limit in [N m],
velocity limit in [rad/s], rotor inertia reflected through the gearbox in [kg m^2]), for
the motor type each joint uses (`MOTORS`: 5020, 4010, 7520-14, 7520-22 and the paired 5020s
of the ankles).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from hmc_app.vocabulary import PALM_SITES

__all__ = [
    "MotorSpec",
    "MOTORS",
    "LEG_JOINTS",
    "WAIST_JOINTS",
    "ARM_JOINTS",
    "LEFT_ARM_JOINTS",
    "RIGHT_ARM_JOINTS",
    "UPPER_BODY_JOINTS",
    "ALL_JOINTS",
    "JOINT_MOTOR",
    "HOME_QPOS",
    "HOME_PELVIS_HEIGHT",
    "KNEES_BENT_QPOS",
    "KNEES_BENT_PELVIS_HEIGHT",
    "PALM_SITES",
    "HEAD_CAMERA",
    "torque_limits",
    "armatures",
    "posture",
    "STIFF_KP",
    "STIFF_KD",
    "COMPLIANT_STIFFNESS",
    "COMPLIANT_DAMPING",
    "DEFAULT_HOLD_KP",
    "DEFAULT_HOLD_KD",
    "ARM_JOINT_DAMPING",
    "COMPLIANT_CARTESIAN_STIFFNESS",
    "COMPLIANT_CARTESIAN_ROT_STIFFNESS",
]


@dataclass(frozen=True)
class MotorSpec:
    """One motor type of the G1.

    torque_limit: peak torque in [N m]; velocity_limit in [rad/s];
    reflected_inertia: rotor inertia seen at the joint in [kg m^2] (used as MuJoCo armature).
    """

    name: str
    torque_limit: float
    velocity_limit: float
    reflected_inertia: float


MOTORS = MappingProxyType(
    {
        "5020": MotorSpec("5020", 25.0, 37.0, 0.003610),
        "4010": MotorSpec("4010", 5.0, 22.0, 0.00425),
        "7520-14": MotorSpec("7520-14", 88.0, 32.0, 0.010178),
        "7520-22": MotorSpec("7520-22", 139.0, 20.0, 0.025102),
        "2x5020": MotorSpec("2x5020", 50.0, 37.0, 0.007219),
    }
)

_LEG = ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
_ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")

LEG_JOINTS: tuple[str, ...] = tuple(f"{s}_{j}_joint" for s in ("left", "right") for j in _LEG)
WAIST_JOINTS: tuple[str, ...] = ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint")
LEFT_ARM_JOINTS: tuple[str, ...] = tuple(f"left_{j}_joint" for j in _ARM)
RIGHT_ARM_JOINTS: tuple[str, ...] = tuple(f"right_{j}_joint" for j in _ARM)
ARM_JOINTS: tuple[str, ...] = LEFT_ARM_JOINTS + RIGHT_ARM_JOINTS
#: The 17 joints driven through `RobotInterface` (waist first, then left arm, right arm).
UPPER_BODY_JOINTS: tuple[str, ...] = WAIST_JOINTS + ARM_JOINTS
#: Unitree SDK2 motor order for the 29-DoF G1.
ALL_JOINTS: tuple[str, ...] = LEG_JOINTS + WAIST_JOINTS + ARM_JOINTS

_MOTOR_OF_JOINT_KIND = {
    "hip_pitch": "7520-14",
    "hip_yaw": "7520-14",
    "hip_roll": "7520-22",
    "knee": "7520-22",
    "ankle_pitch": "2x5020",
    "ankle_roll": "2x5020",
    "waist_yaw": "7520-14",
    "waist_roll": "2x5020",
    "waist_pitch": "2x5020",
    "shoulder_pitch": "5020",
    "shoulder_roll": "5020",
    "shoulder_yaw": "5020",
    "elbow": "5020",
    "wrist_roll": "5020",
    "wrist_pitch": "4010",
    "wrist_yaw": "4010",
}


def _kind(joint: str) -> str:
    core = joint.removesuffix("_joint")
    for side in ("left_", "right_"):
        core = core.removeprefix(side)
    return core


JOINT_MOTOR = MappingProxyType({j: MOTORS[_MOTOR_OF_JOINT_KIND[_kind(j)]] for j in ALL_JOINTS})

#: Home posture from FACTS.md (joint angles in [rad]); joints not named are 0.
HOME_PELVIS_HEIGHT = 0.7837
HOME_QPOS = MappingProxyType(
    {
        "left_hip_pitch_joint": -0.1,
        "right_hip_pitch_joint": -0.1,
        "left_knee_joint": 0.3,
        "right_knee_joint": 0.3,
        "left_ankle_pitch_joint": -0.2,
        "right_ankle_pitch_joint": -0.2,
        "left_shoulder_pitch_joint": 0.2,
        "right_shoulder_pitch_joint": 0.2,
        "left_shoulder_roll_joint": 0.2,
        "right_shoulder_roll_joint": -0.2,
        "left_elbow_joint": 1.28,
        "right_elbow_joint": 1.28,
    }
)
KNEES_BENT_PELVIS_HEIGHT = 0.76
KNEES_BENT_QPOS = MappingProxyType(
    {
        "left_hip_pitch_joint": -0.312,
        "right_hip_pitch_joint": -0.312,
        "left_knee_joint": 0.669,
        "right_knee_joint": 0.669,
        "left_ankle_pitch_joint": -0.363,
        "right_ankle_pitch_joint": -0.363,
        "left_shoulder_pitch_joint": 0.2,
        "right_shoulder_pitch_joint": 0.2,
        "left_shoulder_roll_joint": 0.2,
        "right_shoulder_roll_joint": -0.2,
        "left_elbow_joint": 0.6,
        "right_elbow_joint": 0.6,
    }
)

HEAD_CAMERA = "head_camera"
#: The pelvis IMU's position in the pelvis frame [m] (as in Unitree's description).
IMU_IN_PELVIS = (0.04525, 0.0, -0.08339)


def torque_limits(joints: tuple[str, ...] = ALL_JOINTS) -> np.ndarray:
    """Per-joint motor torque limits in [N m], in the order of `joints`."""
    return np.array([JOINT_MOTOR[j].torque_limit for j in joints])


def armatures(joints: tuple[str, ...] = ALL_JOINTS) -> np.ndarray:
    """Per-joint reflected rotor inertia in [kg m^2], in the order of `joints`."""
    return np.array([JOINT_MOTOR[j].reflected_inertia for j in joints])


def posture(table: MappingProxyType = HOME_QPOS, joints: tuple[str, ...] = ALL_JOINTS) -> np.ndarray:
    """Joint angles in [rad] of a named posture table, in the order of `joints`."""
    return np.array([table.get(j, 0.0) for j in joints])


# -- upper-body gains ---------------------------------------------------------------------------
# Per joint of UPPER_BODY_JOINTS (waist yaw/roll/pitch, then each arm: shoulder pitch/roll/yaw,
# elbow, wrist roll/pitch/yaw): stiffness [N m/rad], damping [N m s/rad].

#: The position expert's stiff default gains.
STIFF_KP = np.array([300.0, 300.0, 300.0] + [100.0, 100.0, 60.0, 80.0, 25.0, 15.0, 15.0] * 2)
STIFF_KD = np.array([6.0, 6.0, 6.0] + [3.0, 3.0, 2.0, 2.0, 0.6, 0.3, 0.3] * 2)
#: The joint-impedance expert's compliant default gains.
COMPLIANT_STIFFNESS = np.array([200.0, 200.0, 200.0] + [20.0, 20.0, 15.0, 15.0, 5.0, 3.0, 3.0] * 2)
COMPLIANT_DAMPING = np.array([5.0, 5.0, 5.0] + [1.5, 1.5, 1.0, 1.0, 0.3, 0.15, 0.15] * 2)
#: The simulator's position hold before any command: firm enough to hold the arms, soft
#: enough for 2 ms steps.
DEFAULT_HOLD_KP = np.array([200.0, 200.0, 200.0] + [80.0, 80.0, 60.0, 60.0, 20.0, 10.0, 10.0] * 2)
DEFAULT_HOLD_KD = np.array([5.0, 5.0, 5.0] + [2.0, 2.0, 1.5, 1.5, 0.5, 0.3, 0.3] * 2)
#: Light joint damping of one arm [N m s/rad] (shoulder p/r/y, elbow, wrist r/p/y) under the
#: Cartesian experts: where the palm Jacobian is weak (reaching along the forearm) Cartesian
#: damping barely reaches the joints, and this keeps those motions from ringing.
ARM_JOINT_DAMPING = np.array([0.15, 0.15, 0.1, 0.1, 0.02, 0.01, 0.01])
#: The compliant-policy baseline's one Cartesian impedance of each palm: translational
#: [N/m] and rotational [N m/rad] stiffness on every axis.
COMPLIANT_CARTESIAN_STIFFNESS = 400.0
COMPLIANT_CARTESIAN_ROT_STIFFNESS = 10.0
