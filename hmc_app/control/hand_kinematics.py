"""Per-tick palm kinematics shared by the Cartesian experts and the force estimator.

For both hands at once (arrays indexed by hand: 0 left, 1 right), from the robot-side
model at the current state:

* palm position p [m] and rotation R in the pelvis frame;
* the 6 x 7 palm Jacobian J over that arm's joints (rows: linear, angular; pelvis axes)
  and the palm twist v = J dq_arm;
* A = (J J^T + lambda^2 I)^-1 J, the damped pseudo-inverse of J^T, twice: with
  lambda^2 = `LAMBDA2_ESTIMATOR` (1e-4) it maps arm torques to a palm wrench (force
  estimator); with lambda^2 = `LAMBDA2_NULLSPACE` (1e-6, regularisation only) it gives
  the null-space projector N = I - J^T A of the Cartesian experts. The projector needs the
  small value: near a singular direction (a singular value of J of 0.03 is common in the
  G1's reach) a larger damping lets the posture torque leak into the palm wrench and
  stiffens the hand far beyond the commanded stiffness;
* the pose error to the current targets, e = (p_d - p, log(R_d R^T)).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from hmc_app.robot.g1_constants import LEFT_ARM_JOINTS, RIGHT_ARM_JOINTS, UPPER_BODY_JOINTS
from hmc_app.robot.robot_model import RobotModel

__all__ = ["HandKinematics", "ARM_INDEX", "WAIST_COLUMNS", "LAMBDA2_ESTIMATOR", "LAMBDA2_NULLSPACE"]

_IDX = {j: i for i, j in enumerate(UPPER_BODY_JOINTS)}
#: (2, 7) columns of each arm's joints in the 17-joint vectors (left row, right row).
ARM_INDEX = np.array([[_IDX[j] for j in LEFT_ARM_JOINTS], [_IDX[j] for j in RIGHT_ARM_JOINTS]])
WAIST_COLUMNS = np.array([0, 1, 2])
# Each arm's columns are contiguous in UPPER_BODY_JOINTS: slicing is cheaper than indexing.
_ARM_SLICES = tuple(slice(int(row[0]), int(row[-1]) + 1) for row in ARM_INDEX)
assert all((np.diff(row) == 1).all() for row in ARM_INDEX)
LAMBDA2_ESTIMATOR = np.diag([1e-5] * 3 + [1e-5] * 3)
LAMBDA2_NULLSPACE = 1e-6
_PALMS = ("left_palm", "right_palm")
_DAMPING = np.stack([LAMBDA2_ESTIMATOR] * 2 + [LAMBDA2_NULLSPACE * np.eye(6)] * 2)
_EYE7 = np.eye(7)


class HandKinematics:
    """Filled by `update` once per tick."""

    def __init__(self) -> None:
        self.position = np.zeros((2, 3))
        self.rotation = np.tile(np.eye(3), (2, 1, 1))
        self.jacobian = np.zeros((2, 6, 7))
        self.twist = np.zeros((2, 6))
        self.jt_pinv = np.zeros((2, 6, 7))
        self.nullspace = np.tile(np.eye(7), (2, 1, 1))
        self.error = np.zeros((2, 6))

    def update(self, model: RobotModel, dq: np.ndarray) -> None:
        for h, palm in enumerate(_PALMS):
            p, r = model.frame_pose_view(palm)
            self.position[h] = p
            self.rotation[h] = r
            self.jacobian[h] = model.frame_jacobian(palm)[:, _ARM_SLICES[h]]
        jac = self.jacobian
        self.twist = (jac @ dq[ARM_INDEX][:, :, None])[:, :, 0]
        jt = jac.transpose(0, 2, 1)
        jjt = jac @ jt
        both = np.linalg.solve(np.concatenate([jjt, jjt]) + _DAMPING, np.concatenate([jac, jac]))
        self.jt_pinv = both[:2]
        self.nullspace = _EYE7 - jt @ both[2:]

    def update_error(self, palm_position: np.ndarray, palm_rotation: np.ndarray) -> np.ndarray:
        """Pose error (2, 6) to the targets: translation [m], rotation vector [rad]."""
        self.error[:, :3] = palm_position - self.position
        for h in range(2):
            self.error[h, 3:] = pin.log3(palm_rotation[h] @ self.rotation[h].T)
        return self.error
