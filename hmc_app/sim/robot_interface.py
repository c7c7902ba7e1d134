"""Re-export: the robot interface lives in `hmc_app.robot.robot_interface` (it is the
robot's, not the simulator's); this name stays for imports written against it."""

from hmc_app.robot.robot_interface import MotorCommand, RobotInterface, RobotState

__all__ = ["MotorCommand", "RobotInterface", "RobotState"]
