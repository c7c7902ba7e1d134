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

The array work is compiled with numba, as explicit loops without allocation (at this size
the overhead of numpy or BLAS calls would exceed the arithmetic): `hand_terms_one` per
hand, called by `hand_terms` (for `HandKinematics.update` from a pinocchio `RobotModel`)
and by the meta-controller's compiled tick, which fills the same `HandKinematics` arrays
from its own rigid-body pass (`hmc_app.control.rigid_body`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hmc_app.robot.g1_constants import LEFT_ARM_JOINTS, RIGHT_ARM_JOINTS, UPPER_BODY_JOINTS
from hmc_app.robot.robot_model import RobotModel
from hmc_app.vocabulary import PALM_SITES

__all__ = [
    "HandKinematics",
    "ARM_INDEX",
    "WAIST_COLUMNS",
    "LAMBDA2_ESTIMATOR",
    "LAMBDA2_NULLSPACE",
    "log3",
    "log3_into",
    "hand_terms",
    "hand_terms_one",
    "HAND_WORK",
]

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
#: Size of `hand_terms_one`'s scratch array.
HAND_WORK = 129


@njit(cache=True)
def log3_into(r, out):
    """out (3,) = the rotation vector [rad] of the rotation matrix r (the SO(3) logarithm)."""
    c = 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)
    c = min(1.0, max(-1.0, c))
    theta = np.arccos(c)
    w0, w1, w2 = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    if theta < 1e-6:
        out[0], out[1], out[2] = 0.5 * w0, 0.5 * w1, 0.5 * w2
    elif np.pi - theta < 1e-4:
        # Near pi the antisymmetric part vanishes: the axis is the largest column of the
        # symmetric part (R + R^T) / 2 - cos(theta) I = (1 - cos theta) a a^T, signed by w
        # (as hmc_app.geometry.so3_log).
        k = 0
        for i in range(1, 3):
            if r[i, i] > r[k, k]:
                k = i
        for i in range(3):
            out[i] = 0.5 * (r[i, k] + r[k, i])
        out[k] = r[k, k] - c
        if out[0] * w0 + out[1] * w1 + out[2] * w2 < 0.0:
            for i in range(3):
                out[i] = -out[i]
        n = np.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
        for i in range(3):
            out[i] = theta * out[i] / n if n > 0 else 0.0
    else:
        f = theta / (2.0 * np.sin(theta))
        out[0], out[1], out[2] = f * w0, f * w1, f * w2


@njit(cache=True)
def log3(r):
    """Rotation vector [rad] of a rotation matrix (the SO(3) logarithm)."""
    out = np.empty(3)
    log3_into(r, out)
    return out


@njit(cache=True)
def _cholesky(a, lam, low, inv_diag):
    """Lower-triangular low with low low^T = a + lam, for small symmetric positive-definite
    a + lam (no LAPACK call, whose overhead dominates at 6 x 6); reads the lower triangles.
    inv_diag: 1 / diag(low), so the solves multiply instead of divide."""
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j] + lam[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = np.sqrt(max(acc, 1e-300))
                inv_diag[i] = 1.0 / low[i, i]
            else:
                low[i, j] = acc * inv_diag[j]


# The loops below run the innermost index over independent sums (the columns of a
# right-hand side, the entries of a product), so they do not wait on one long chain of
# dependent additions.


@njit(cache=True)
def _forward_solve(low, inv_diag, b, y):
    """y = low^-1 b."""
    n, m = b.shape
    for i in range(n):
        for c in range(m):
            y[i, c] = b[i, c]
        for k in range(i):
            f = low[i, k]
            for c in range(m):
                y[i, c] -= f * y[k, c]
        for c in range(m):
            y[i, c] *= inv_diag[i]


@njit(cache=True)
def _backward_solve_in_place(low, inv_diag, y):
    """y = low^-T y."""
    n, m = y.shape
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            f = low[k, i]
            for c in range(m):
                y[i, c] -= f * y[k, c]
        for c in range(m):
            y[i, c] *= inv_diag[i]


@njit(cache=True)
def hand_terms_one(j, dq_arm, position, rotation, p_d, r_d, lam_est, lam_ns, twist, jt_pinv, nullspace, error, work):
    """One hand: twist (6,), jt_pinv (6, 7), nullspace (7, 7) and error (6,) from its 6 x 7
    Jacobian j, arm velocities dq_arm (7,), pose (position, rotation) and target (p_d, r_d).
    work: (`HAND_WORK`,) scratch.

    With A = J J^T + Lambda = L L^T (Cholesky): A^-1 J = L^-T (L^-1 J), and the projector's
    J^T A^-1 J = Y^T Y with Y = L^-1 J (symmetric by construction)."""
    jjt = work[0:36].reshape((6, 6))
    low = work[36:72].reshape((6, 6))
    y = work[72:114].reshape((6, 7))
    rel = work[114:123].reshape((3, 3))
    inv_diag = work[123:129]
    for r in range(6):
        twist[r] = 0.0
        for s in range(r + 1):
            jjt[r, s] = 0.0
    for c in range(7):
        for r in range(6):
            f = j[r, c]
            twist[r] += f * dq_arm[c]
            for s in range(r + 1):
                jjt[r, s] += f * j[s, c]
    # jt_pinv = (J J^T + lam_est)^-1 J
    _cholesky(jjt, lam_est, low, inv_diag)
    _forward_solve(low, inv_diag, j, jt_pinv)
    _backward_solve_in_place(low, inv_diag, jt_pinv)
    # nullspace = I - Y^T Y, Y = L^-1 J with L L^T = J J^T + lam_ns
    _cholesky(jjt, lam_ns, low, inv_diag)
    _forward_solve(low, inv_diag, j, y)
    for r in range(7):
        for s in range(7):
            nullspace[r, s] = 1.0 if r == s else 0.0
    for k in range(6):
        for r in range(7):
            f = y[k, r]
            for s in range(7):
                nullspace[r, s] -= f * y[k, s]
    for k in range(3):
        error[k] = p_d[k] - position[k]
    # log(R_d R^T)
    for a in range(3):
        for b in range(3):
            rel[a, b] = r_d[a, 0] * rotation[b, 0] + r_d[a, 1] * rotation[b, 1] + r_d[a, 2] * rotation[b, 2]
    log3_into(rel, error[3:])


@njit(cache=True)
def hand_terms(jac, dq, position, rotation, p_d, r_d, arm_start, lam_est, lam_ns, twist, jt_pinv, nullspace, error):
    """Fill twist (2, 6), jt_pinv (2, 6, 7), nullspace (2, 7, 7) and error (2, 6)."""
    work = np.empty(HAND_WORK)
    for h in range(2):
        c0 = arm_start[h]
        hand_terms_one(
            jac[h],
            dq[c0 : c0 + 7],
            position[h],
            rotation[h],
            p_d[h],
            r_d[h],
            lam_est,
            lam_ns,
            twist[h],
            jt_pinv[h],
            nullspace[h],
            error[h],
            work,
        )


class HandKinematics:
    """The arrays above, filled once per tick: by `update` from a pinocchio `RobotModel`, or
    in place by the meta-controller's compiled tick."""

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
        for h, palm in enumerate(PALM_SITES):
            p, r = model.frame_pose_view(palm)
            self.position[h] = p
            self.rotation[h] = r
            self.jacobian[h] = model.frame_jacobian(palm)[:, _ARM_SLICES[h]]

    def update(
        self,
        model: RobotModel,
        dq: np.ndarray,
        palm_position: np.ndarray | None = None,
        palm_rotation: np.ndarray | None = None,
    ) -> None:
        """Everything above for the current model state; the pose error is to the given
        palm targets (zero error when none are given)."""
        self.read_model(model)
        hand_terms(
            self.jacobian,
            np.ascontiguousarray(dq, dtype=float),
            self.position,
            self.rotation,
            self.position if palm_position is None else palm_position,
            self.rotation if palm_rotation is None else palm_rotation,
            ARM_START,
            LAMBDA2_ESTIMATOR,
            LAMBDA2_NULLSPACE,
            self.twist,
            self.jt_pinv,
            self.nullspace,
            self.error,
        )
