"""Per-tick palm kinematics shared by the Cartesian experts and the force estimator.

For both hands (arrays indexed by hand: 0 left, 1 right), from the robot-side model at
the current state:

* palm position p [m] and rotation R in the pelvis frame;
* the 6 x 7 palm Jacobian J over that arm's joints (rows: linear, angular; pelvis axes)
  and the palm twist v = J dq_arm;
* A = (J J^T + Lambda)^-1 J, the damped pseudo-inverse of J^T, twice: with
  Lambda = `LAMBDA2_ESTIMATOR` (1e-4 I) it maps arm torques to a palm wrench (force
  estimator); with Lambda = `LAMBDA2_NULLSPACE` (1e-6 I, regularisation only) it gives
  the null-space projector N = I - J^T A of the Cartesian experts. The projector needs the
  small value: near a singular direction (a singular value of J of 0.03 is common in the
  G1's reach) a larger damping lets the posture torque leak into the palm wrench and
  stiffens the hand far beyond the commanded stiffness;
* the pose error to the current targets, e = (p_d - p, log(R_d R^T)).

The array work is compiled with numba (`hand_terms`), since at 500 Hz the cost of many
small numpy calls would exceed the physics step itself.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hmc_app.robot.g1_constants import LEFT_ARM_JOINTS, RIGHT_ARM_JOINTS, UPPER_BODY_JOINTS
from hmc_app.robot.robot_model import RobotModel

__all__ = ["HandKinematics", "ARM_INDEX", "WAIST_COLUMNS", "LAMBDA2_ESTIMATOR", "LAMBDA2_NULLSPACE",
           "log3", "hand_terms"]

_IDX = {j: i for i, j in enumerate(UPPER_BODY_JOINTS)}
#: (2, 7) columns of each arm's joints in the 17-joint vectors (left row, right row).
ARM_INDEX = np.array([[_IDX[j] for j in LEFT_ARM_JOINTS], [_IDX[j] for j in RIGHT_ARM_JOINTS]])
WAIST_COLUMNS = np.array([0, 1, 2])
# Each arm's columns are contiguous in UPPER_BODY_JOINTS: slicing is cheaper than indexing.
_ARM_SLICES = tuple(slice(int(row[0]), int(row[-1]) + 1) for row in ARM_INDEX)
assert all((np.diff(row) == 1).all() for row in ARM_INDEX)
#: First column of each arm in the 17-joint vectors.
ARM_START = np.array([int(row[0]) for row in ARM_INDEX])
LAMBDA2_ESTIMATOR = 1e-4 * np.eye(6)
LAMBDA2_NULLSPACE = 1e-6 * np.eye(6)
_PALMS = ("left_palm", "right_palm")


@njit(cache=True)
def log3(r):
    """Rotation vector [rad] of a rotation matrix (the SO(3) logarithm)."""
    c = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    theta = np.arccos(c)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if theta < 1e-6:
        return 0.5 * w
    if np.pi - theta < 1e-4:
        # Near pi the antisymmetric part vanishes: take the axis from the symmetric part.
        k = int(np.argmax(np.array([r[0, 0], r[1, 1], r[2, 2]])))
        axis = 0.5 * (r[:, k] + r[k, :])
        axis[k] = np.sqrt(max(0.0, 0.5 * (r[k, k] + 1.0)))
        n = np.sqrt(axis @ axis)
        return theta * axis / n if n > 0 else np.zeros(3)
    return theta / (2.0 * np.sin(theta)) * w


@njit(cache=True)
def _spd_solve(a, b):
    """X with A X = B for a small symmetric positive-definite A (Cholesky; no LAPACK call,
    whose overhead dominates at 6 x 6)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = np.sqrt(max(acc, 1e-300))
            else:
                low[i, j] = acc / low[j, j]
    m = b.shape[1]
    y = np.empty((n, m))
    for c in range(m):
        for i in range(n):
            acc = b[i, c]
            for k in range(i):
                acc -= low[i, k] * y[k, c]
            y[i, c] = acc / low[i, i]
        for i in range(n - 1, -1, -1):
            acc = y[i, c]
            for k in range(i + 1, n):
                acc -= low[k, i] * y[k, c]
            y[i, c] = acc / low[i, i]
    return y


@njit(cache=True)
def hand_terms(jac, dq, position, rotation, p_d, r_d, arm_start, lam_est, lam_ns, twist, jt_pinv, nullspace, error):
    """Fill twist (2, 6), jt_pinv (2, 6, 7), nullspace (2, 7, 7) and error (2, 6)."""
    for h in range(2):
        c0 = arm_start[h]
        j = jac[h]
        twist[h] = j @ dq[c0:c0 + 7]
        jjt = j @ j.T
        jt_pinv[h] = _spd_solve(jjt + lam_est, j)
        nullspace[h] = np.eye(7) - j.T @ _spd_solve(jjt + lam_ns, j)
        error[h, :3] = p_d[h] - position[h]
        error[h, 3:] = log3(r_d[h] @ rotation[h].T)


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

    def read_model(self, model: RobotModel) -> None:
        """Copy palm poses and Jacobians from the (already updated) robot model."""
        for h, palm in enumerate(_PALMS):
            p, r = model.frame_pose_view(palm)
            self.position[h] = p
            self.rotation[h] = r
            self.jacobian[h] = model.frame_jacobian(palm)[:, _ARM_SLICES[h]]

    def update(self, model: RobotModel, dq: np.ndarray, palm_position: np.ndarray | None = None,
               palm_rotation: np.ndarray | None = None) -> None:
        """Everything above for the current model state; the pose error is to the given
        palm targets (zero error when none are given)."""
        self.read_model(model)
        hand_terms(self.jacobian, np.ascontiguousarray(dq, dtype=float), self.position, self.rotation,
                   self.position if palm_position is None else palm_position,
                   self.rotation if palm_rotation is None else palm_rotation,
                   ARM_START, LAMBDA2_ESTIMATOR, LAMBDA2_NULLSPACE, self.twist, self.jt_pinv, self.nullspace, self.error)
