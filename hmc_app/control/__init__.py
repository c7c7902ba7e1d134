"""HMC-Controller: four expert controllers, their torque-space blend, safety, and the
sensorless palm force estimator. Everything here runs from `RobotState` and the
robot-side model only (never from simulator internals)."""

from hmc_app.control.cartesian_impedance import CartesianImpedanceProfile
from hmc_app.control.force_estimator import MomentumObserver, palm_wrenches
from hmc_app.control.hybrid_force_position import HybridForcePositionProfile
from hmc_app.control.joint_impedance import JointImpedanceProfile
from hmc_app.control.meta_controller import (
    EXPERTS,
    ControllerStatus,
    ExpertProfiles,
    MetaController,
    MetaControllerConfig,
    check_weights,
)
from hmc_app.control.position_controller import PositionProfile
from hmc_app.control.targets import ControlTargets

__all__ = [
    "EXPERTS",
    "CartesianImpedanceProfile",
    "ControlTargets",
    "ControllerStatus",
    "ExpertProfiles",
    "HybridForcePositionProfile",
    "JointImpedanceProfile",
    "MetaController",
    "MetaControllerConfig",
    "MomentumObserver",
    "PositionProfile",
    "check_weights",
    "palm_wrenches",
]
