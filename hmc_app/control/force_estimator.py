"""Contact force without a force sensor: a generalized momentum observer on the joint
torques (De Luca and Mattone 2005; the formulation of orocos KDL's
ChainExternalWrenchEstimator), mapped to a wrench at each palm.

Robot dynamics with an external joint torque tau_ext:  M ddq + C dq + g = tau + tau_ext.
With the generalized momentum p = M dq, dp/dt = tau + C^T dq - g + tau_ext, so the residual

    r(t) = K_o [ p(t) - p(0) - integral_0^t (tau + C^T dq - g + r) ds ]

obeys dr/dt = K_o (tau_ext - r): a first-order low-pass of tau_ext with cutoff
K_o / (2 pi). Default K_o = `OBSERVER_GAIN` = 80 1/s (about 13 Hz, time constant 12.5 ms):
fast enough to follow a hand hooking a handle and a latch letting go, slow enough to reject
the 500 Hz torque ripple. tau is the torque
the motors actually applied (RobotState.tau); p = M dq, C^T dq and g come from the
robot-side model (in the meta-controller's tick from its compiled rigid-body pass,
`hmc_app.control.rigid_body`, which yields M dq and C^T dq without forming M or C;
`MomentumObserver.update` takes them from a pinocchio `RobotModel`). Everything is
computed from RobotState only.

Wrench at each palm, the contact model. Each hand is assumed to be touched at its palm
site only, by one wrench (force and moment); nothing else on the robot touches anything. Two
solves turn r into those wrenches (`MetaControllerConfig.palm_wrench_solve`):

* "joint" (the default; `joint_palm_wrenches_into` in the tick): both hands' wrenches at
  once from all 17 residuals, the waist's included (a force along a straight arm still turns
  the waist), with a Tikhonov prior that prefers a force to a moment where the two look alike:

    [F_l; F_r] = argmin |W^1/2 (A F - r)|^2 + |Lambda F|^2 = (A^T W A + Lambda^2)^-1 A^T W r,
    A = [J_l^T  J_r^T] (17 x 12, each J over the waist and its own arm, zero on the other
    arm's columns),  Lambda = diag(lambda_f I3, lambda_m I3) per hand
    (lambda_f = `FORCE_DAMPING`, lambda_m = `MOMENT_DAMPING`).

  W = diag(w) leaves out the joints at their position limits: a joint pressed against its
  stop carries the stop's torque in its residual, which no palm wrench explains (a wrist
  bent to its pitch limit while the hand pushes reads 2-4 N m there). From the robot's own
  joint ranges (`RobotModel.position_limits`), w_i = clip(d_i / delta, 0, 1), d_i the
  joint's distance [rad] to its nearer limit and delta = `LIMIT_BAND`; the palm's remaining
  9 or 10 rows still determine its 6 unknowns.

* "arm" (the solve of policies trained before the joint one): each palm from its arm's 7
  residuals through the damped pseudo-inverse of J^T (J the 6 x 7 palm Jacobian over the arm):

    F_ext = (J J^T + lambda^2 I)^-1 J r_arm         (lambda^2 = 1e-4, `HandKinematics`)

F_ext is the wrench the environment applies to the palm; the force the palm exerts on the
environment is -F_ext[:3]. A dead-band is not applied: the bias at rest is what the model
error leaves (under 0.01 N on the simulated G1).

Where it fails (measured by `hmc bench estimator`, tables in docs/benchmarks.md):

* Contacts elsewhere on the robot: an elbow pressed on the torso or a wrist on a thigh loads
  the same joints, and both solves read it as a palm wrench (90th percentiles of several
  hundred per cent in the squeeze and the wipe where the scripts let an elbow or a wrist
  touch).
* The arm near straight (elbow about 1.3-1.6 rad): the 6 x 7 Jacobian is nearly singular
  (smallest singular value about 0.002), a palm force along the arm makes almost no torque
  at the arm's joints, and the arm solve reads it as a palm moment (median errors of
  60-90 % in that band). The joint solve reads it through the waist; `palm_wrench_conditioning`
  reports each solve's conditioning, and the page labels the arrow unreliable below
  `WELL_CONDITIONED`.
* Joints on their stops: a stop's torque is external to the model, like a contact's; the
  joint solve leaves a joint at its limit out (W above), so a wrist bent to its stop while
  the hand pushes is read right (the drawer's reach, where the right wrist sits on its roll
  and pitch stops for a sixth of the episode, read 21-23 % median error before). Where so
  many of an arm's joints are at their stops that fewer than six rows remain for its palm,
  the prior pulls the unseen directions of that palm's wrench to zero. The arm solve does
  not leave them out.
* Fast-changing forces: the residual is the external torque low-passed at K_o, so a
  force that changes within about 1 / K_o (a latch letting go, a hand hitting an edge) is
  read late, and a contact made and broken from one 2 ms step to the next is read as its
  average. The hands' soft skin (`hmc_app.robot.g1_description.HAND_SKIN_SOLIMP`) keeps the
  simulated hand from doing the latter on a handle; against the true force low-passed the
  same way, the estimate is within 0-3 % (median) in every task's scripted contact
  (`hmc bench estimator`, the lag-free column).
* A moving base: the pelvis's turn (the gyro) and its acceleration (the accelerometer) enter
  the model, its linear velocity does not, and what a base that drives and stops leaves in
  the estimate grows with K_o (0.4 m/s back and a stop, nothing touched: 1.4 N median and
  3.7 N at the 90th percentile while driving at K_o = 80 1/s, 0.6 N and 1.8 N at 40).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hmc_app.control.hand_kinematics import ARM_START, HandKinematics
from hmc_app.robot.robot_model import RobotModel
from hmc_app.vocabulary import observer_gain

__all__ = [
    "MomentumObserver",
    "OBSERVER_GAIN",
    "apparent_gravity_into",
    "palm_wrenches",
    "palm_wrenches_into",
    "observer_step",
    "joint_palm_wrenches_into",
    "joint_prior",
    "FORCE_DAMPING",
    "MOMENT_DAMPING",
    "JOINT_WORK",
    "WELL_CONDITIONED",
    "LIMIT_BAND",
    "limit_weights_into",
]


#: [1/s] The observer's default gain K_o (a time constant of 12.5 ms). At 40 1/s two of the
#: drawer's nine succeeding scripted episodes read 37-46 % at the 90th percentile, lag in the
#: hooked pull (`hmc bench estimator --observer-gain 40`); at 80 every succeeding scripted
#: episode of every task meets the floors. The price:
#: what the base's own motion leaves in the estimate grows with K_o (a base driving back at
#: 0.4 m/s and stopping, nothing touched: 90th percentile 1.6 N at 40 1/s, 2.9 N at 80).
OBSERVER_GAIN = 80.0


class MomentumObserver:
    """External joint torque estimate r [N m] for the 17 upper-body joints.

    gain: K_o [1/s]. Call `update` once per control tick with the model already updated to
    the tick's state. (The meta-controller advances the same state arrays with
    `observer_step` from its compiled tick, with M dq and C^T dq from
    `hmc_app.control.rigid_body`.)
    """

    def __init__(self, n: int, *, gain: float = OBSERVER_GAIN) -> None:
        self.gain = observer_gain(gain)
        self.residual = np.zeros(n)
        self._integral = np.zeros(n)
        self._p0 = np.zeros(n)
        #: [0]: whether p(0) has been taken (the first `update` after `reset` takes it).
        self._primed = np.zeros(1, dtype=np.bool_)

    def reset(self) -> None:
        self.residual[:] = 0.0
        self._integral[:] = 0.0
        self._p0[:] = 0.0
        self._primed[0] = False

    def set_gain(self, gain: float) -> None:
        """K_o [1/s] from the next update on, without a jump: r = K_o e with
        e = p - p0 - integral, so the integral takes up the difference, e' = r / K_o',
        and the residual carries over."""
        gain = observer_gain(gain)
        self._integral += self.residual / self.gain - self.residual / gain
        self.gain = gain

    def update(
        self, model: RobotModel, dq: np.ndarray, tau: np.ndarray, dt: float, imu_acc: np.ndarray | None = None
    ) -> np.ndarray:
        """Advance by dt [s] with measured joint velocities dq and applied torques tau. With
        the accelerometer's specific force imu_acc [m/s^2, pelvis frame], gravity is the
        apparent one, -imu_acc, so the pelvis's own acceleration is not read as contact."""
        dq = np.ascontiguousarray(dq, dtype=float)
        p = model.mass_matrix() @ dq
        use_acc = imu_acc is not None and bool(np.isfinite(imu_acc).all())
        gravity = model.field_torques(-np.asarray(imu_acc)) if use_acc else model.gravity_torques()
        beta = gravity - model.coriolis_matrix().T @ dq
        observer_step(
            p,
            beta,
            np.ascontiguousarray(tau, dtype=float),
            self._p0,
            self._primed,
            self._integral,
            self.residual,
            self.gain,
            dt,
        )
        return self.residual


@njit(cache=True)
def observer_step(p, beta, tau, p0, primed, integral, residual, gain, dt):
    """r = K_o (p - p0 - integral(tau - beta + r) dt), in place, with p = M dq and
    beta = g - C^T dq; the first step after a reset takes p0 = p."""
    if not primed[0]:
        for i in range(p.shape[0]):
            p0[i] = p[i]
        primed[0] = True
    for i in range(p.shape[0]):
        integral[i] += (tau[i] - beta[i] + residual[i]) * dt
    for i in range(p.shape[0]):
        residual[i] = gain * (p[i] - p0[i] - integral[i])


@njit(cache=True)
def apparent_gravity_into(acc, w, w_prev, imu_offset, dt, out):
    """out = g - a_o [m/s^2, pelvis frame]: the apparent gravity at the pelvis origin of a
    pelvis accelerating at a_o, from the accelerometer's specific force at the IMU, which
    sits at r = imu_offset from the origin of a rigid pelvis turning at w (the gyro):
    f = a_o + alpha x r + w x (w x r) - g, so g - a_o = -(f - alpha x r - w x (w x r)),
    alpha = (w - w_prev) / dt. The observer integrates this term, so the difference quotient
    adds no noise of its own: its integral is the gyro's change times r."""
    r0, r1, r2 = imu_offset[0], imu_offset[1], imu_offset[2]
    w0, w1, w2 = w[0], w[1], w[2]
    al0, al1, al2 = (w0 - w_prev[0]) / dt, (w1 - w_prev[1]) / dt, (w2 - w_prev[2]) / dt
    c0, c1, c2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0  # w x r
    out[0] = -(acc[0] - (al1 * r2 - al2 * r1) - (w1 * c2 - w2 * c1))
    out[1] = -(acc[1] - (al2 * r0 - al0 * r2) - (w2 * c0 - w0 * c2))
    out[2] = -(acc[2] - (al0 * r1 - al1 * r0) - (w0 * c1 - w1 * c0))


def palm_wrenches(residual: np.ndarray, hands: HandKinematics) -> np.ndarray:
    """(2, 6) external wrench on each palm (force [N], moment [N m], pelvis axes)."""
    out = np.empty((2, 6))
    palm_wrenches_into(residual, hands.jt_pinv, ARM_START, out)
    return out


@njit(cache=True)
def palm_wrenches_into(residual, jt_pinv, arm_start, out):
    """out (2, 6) = the palm wrench of each hand, jt_pinv[h] r_arm."""
    for h in range(2):
        c0 = arm_start[h]
        for r in range(6):
            acc = 0.0
            for c in range(7):
                acc += jt_pinv[h, r, c] * residual[c0 + c]
            out[h, r] = acc


#: The smallest singular value [-] of the Jacobian a palm wrench is solved through
#: (`MetaController.palm_wrench_conditioning`) below which the estimate is flagged as
#: unreliable. In scripted task contact (`hmc bench estimator`) the arm-only solve's median
#: error was 63-93 % at 0.0015-0.023 and 1-16 % at 0.044-0.095; the joint solve's 6 x 10
#: Jacobian stayed above 0.059 in every task.
WELL_CONDITIONED = 0.03
#: The joint solve's prior: lambda_f [m] on each palm force, lambda_m [1] on each palm moment.
FORCE_DAMPING = 0.01
MOMENT_DAMPING = 0.1
#: [rad] Within this of a position limit a joint's torque counts less in the joint solve,
#: and at the limit not at all (`limit_weights_into`).
LIMIT_BAND = 0.02
#: Size of `joint_palm_wrenches_into`'s scratch array (a 12 x 13 augmented system).
JOINT_WORK = 12 * 13


def joint_prior(force_damping: float = FORCE_DAMPING, moment_damping: float = MOMENT_DAMPING) -> np.ndarray:
    """The diagonal of Lambda^2 (12,) in the unknowns' order (left force, left moment, right
    force, right moment)."""
    return np.tile(np.r_[np.full(3, force_damping**2), np.full(3, moment_damping**2)], 2)


@njit(cache=True)
def limit_weights_into(q, lower, upper, band, out):
    """out (n,) = clip(min(q - lower, upper - q) / band, 0, 1): each joint's weight [-] in the
    joint solve, 0 at or past a position limit [rad], 1 farther than band [rad] from both."""
    for i in range(q.shape[0]):
        d = min(q[i] - lower[i], upper[i] - q[i]) / band
        out[i] = 0.0 if d <= 0.0 else (1.0 if d >= 1.0 else d)


@njit(cache=True)
def joint_palm_wrenches_into(residual, arm_jacobian, waist_jacobian, arm_start, row_weight, prior, work, out):
    """out (2, 6) = both palms' wrenches from the 17 residuals: the normal equations
    (A^T W A + diag(prior)) F = A^T W r, W = diag(row_weight) (17,), A's block of hand h being its waist columns
    (waist_jacobian[h], 6 x 3, on the waist's rows) and its arm columns (arm_jacobian[h],
    6 x 7, on its arm's rows), solved by Gaussian elimination on the symmetric positive
    definite 12 x 12 system (work: JOINT_WORK scratch)."""
    n = 12
    m = work.reshape(n, n + 1)
    for a in range(n):
        ha, ka = a // 6, a % 6
        for b in range(n):
            hb, kb = b // 6, b % 6
            acc = 0.0
            for i in range(3):  # the waist carries both hands' loads
                acc += waist_jacobian[ha, ka, i] * row_weight[i] * waist_jacobian[hb, kb, i]
            if ha == hb:
                c0 = arm_start[ha]
                for c in range(7):
                    acc += arm_jacobian[ha, ka, c] * row_weight[c0 + c] * arm_jacobian[ha, kb, c]
            m[a, b] = acc
        m[a, a] += prior[a]
        acc = 0.0
        for i in range(3):
            acc += waist_jacobian[ha, ka, i] * row_weight[i] * residual[i]
        c0 = arm_start[ha]
        for c in range(7):
            acc += arm_jacobian[ha, ka, c] * row_weight[c0 + c] * residual[c0 + c]
        m[a, n] = acc
    for p in range(n):  # no pivoting needed: the matrix is positive definite
        inv = 1.0 / m[p, p]
        for r in range(p + 1, n):
            f = m[r, p] * inv
            if f != 0.0:
                for c in range(p, n + 1):
                    m[r, c] -= f * m[p, c]
    for p in range(n - 1, -1, -1):
        acc = m[p, n]
        for c in range(p + 1, n):
            acc -= m[p, c] * m[c, n]
        m[p, n] = acc / m[p, p]
    for a in range(n):
        out[a // 6, a % 6] = m[a, n]
