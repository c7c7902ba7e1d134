"""What every expert tracks at one tick: joint targets and per-hand palm pose targets.

All Cartesian quantities are in the pelvis frame (the robot knows no world position):
positions in [m], rotations as 3x3 matrices, velocities (linear [m/s], angular [rad/s]).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hmc_app.control.validation import as_vector
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.vocabulary import HANDS

__all__ = ["ControlTargets", "HANDS"]

_N = len(UPPER_BODY_JOINTS)


@dataclass
class ControlTargets:
    """q_d, dq_d: joint targets (17, `UPPER_BODY_JOINTS` order) [rad], [rad/s], used by the
    joint-space experts and as the null-space posture of the Cartesian ones.
    palm_position (2, 3), palm_rotation (2, 3, 3), palm_velocity (2, 6): per hand (left,
    right) palm targets for the Cartesian experts."""

    q_d: np.ndarray
    dq_d: np.ndarray = field(default_factory=lambda: np.zeros(_N))
    palm_position: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    palm_rotation: np.ndarray = field(default_factory=lambda: np.tile(np.eye(3), (2, 1, 1)))
    palm_velocity: np.ndarray = field(default_factory=lambda: np.zeros((2, 6)))

    def __post_init__(self) -> None:
        self.q_d = as_vector("ControlTargets", "q_d", self.q_d, (_N,))
        self.dq_d = as_vector("ControlTargets", "dq_d", self.dq_d, (_N,))
        self.palm_position = as_vector("ControlTargets", "palm_position", self.palm_position, (2, 3))
        self.palm_rotation = as_vector("ControlTargets", "palm_rotation", self.palm_rotation, (2, 3, 3))
        self.palm_velocity = as_vector("ControlTargets", "palm_velocity", self.palm_velocity, (2, 6))
        # Re-orthonormalise rotations so a slightly drifted matrix is still a rotation.
        for h in range(2):
            u, _, vt = np.linalg.svd(self.palm_rotation[h])
            self.palm_rotation[h] = u @ vt
