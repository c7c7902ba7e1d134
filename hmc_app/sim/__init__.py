"""Simulation: scenes, the simulator loop that owns MjData, the robot interface, the
whole-body stand-in, motor heating and the task scenes."""

from hmc_app.robot.robot_interface import MotorCommand, RobotInterface, RobotState
from hmc_app.sim.sim_robot import SimRobot
from hmc_app.sim.simulation import CONTROL_DT, Simulation
from hmc_app.sim.tasks import TASKS, VARIATIONS, make_task
from hmc_app.sim.whole_body import WholeBodyCommand, WholeBodyStandIn

__all__ = [
    "CONTROL_DT",
    "MotorCommand",
    "RobotInterface",
    "RobotState",
    "SimRobot",
    "Simulation",
    "TASKS",
    "VARIATIONS",
    "WholeBodyCommand",
    "WholeBodyStandIn",
    "make_task",
]
