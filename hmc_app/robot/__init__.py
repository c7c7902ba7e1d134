"""The Unitree G1 description (MjSpec, built in code), its constants, the robot-side
pinocchio model, and loading of user-supplied G1 MJCF files."""

from hmc_app.robot.g1_constants import (
    ALL_JOINTS,
    ARM_JOINTS,
    HOME_QPOS,
    LEG_JOINTS,
    PALM_SITES,
    UPPER_BODY_JOINTS,
    WAIST_JOINTS,
    posture,
    torque_limits,
)
from hmc_app.robot.g1_description import build_g1_spec, equip_g1_spec
from hmc_app.robot.robot_interface import MotorCommand, RobotInterface, RobotState
from hmc_app.robot.robot_model import RobotModel
from hmc_app.robot.robot_xml import load_robot_spec

__all__ = [
    "ALL_JOINTS",
    "ARM_JOINTS",
    "HOME_QPOS",
    "LEG_JOINTS",
    "PALM_SITES",
    "UPPER_BODY_JOINTS",
    "WAIST_JOINTS",
    "MotorCommand",
    "RobotInterface",
    "RobotModel",
    "RobotState",
    "build_g1_spec",
    "equip_g1_spec",
    "load_robot_spec",
    "posture",
    "torque_limits",
]
