"""Contact force without a force sensor: a generalized momentum observer on the joint
torques (De Luca and Mattone 2005; the formulation of orocos KDL's
ChainExternalWrenchEstimator), mapped to a wrench at each palm.

Robot dynamics with an external joint torque tau_ext:  M ddq + C dq + g = tau + tau_ext.
With the generalized momentum p = M dq, dp/dt = tau + C^T dq - g + tau_ext, so the residual

    r(t) = K_o [ p(t) - p(0) - integral_0^t (tau + C^T dq - g + r) ds ]

obeys dr/dt = K_o (tau_ext - r): a first-order low-pass of tau_ext with cutoff
K_o / (2 pi). Default K_o = 40 1/s (about 6 Hz, time constant 25 ms): fast enough for a
teleoperator's force cue, slow enough to reject the 500 Hz torque ripple. tau is the torque
the motors actually applied (RobotState.tau), M, C, g come from the robot-side model.
Everything is computed from RobotState only.

Wrench at each palm: the arm's share of r maps to the palm through the damped
pseudo-inverse of J^T (J the 6 x 7 palm Jacobian over the arm's joints):

    F_ext = (J J^T + lambda^2 I)^-1 J r_arm         (lambda^2 = 1e-4, `HandKinematics`)

F_ext is the wrench the environment applies to the palm; the force the palm exerts on the
environment is -F_ext[:3]. A dead-band is not applied: the bias at rest is what the model
error leaves (under 1 N on the simulated G1).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hmc_app.control.hand_kinematics import ARM_START, HandKinematics
from hmc_app.errors import ConfigError
from hmc_app.robot.robot_model import RobotModel

__all__ = ["MomentumObserver", "palm_wrenches"]



class MomentumObserver:
    """External joint torque estimate r [N m] for the 17 upper-body joints.

    gain: K_o [1/s]. Call `update` once per control tick with the model already updated to
    the tick's state.
    """

    def __init__(self, n: int, *, gain: float = 40.0) -> None:
        if not np.isfinite(gain) or gain <= 0:
            raise ConfigError("MomentumObserver.gain must be positive [1/s]")
        self.gain = float(gain)
        self.residual = np.zeros(n)
        self._integral = np.zeros(n)
        self._p0: np.ndarray | None = None

    def reset(self) -> None:
        self.residual[:] = 0.0
        self._integral[:] = 0.0
        self._p0 = None

    def update(self, model: RobotModel, dq: np.ndarray, tau: np.ndarray, dt: float) -> np.ndarray:
        """Advance by dt [s] with measured joint velocities dq and applied torques tau."""
        if self._p0 is None:
            self._p0 = model.mass_matrix() @ dq
        _observer_step(model.mass_matrix(), model.coriolis_matrix(), model.gravity_torques(),
                       np.ascontiguousarray(dq, dtype=float), np.ascontiguousarray(tau, dtype=float),
                       self._p0, self._integral, self.residual, self.gain, dt)
        return self.residual


@njit(cache=True)
def _observer_step(mass, coriolis, gravity, dq, tau, p0, integral, residual, gain, dt):
    """r = K_o (M dq - p0 - integral(tau + C^T dq - g + r) dt), in place."""
    p = mass @ dq
    beta = gravity - coriolis.T @ dq
    integral += (tau - beta + residual) * dt
    residual[:] = gain * (p - p0 - integral)


def palm_wrenches(residual: np.ndarray, hands: HandKinematics) -> np.ndarray:
    """(2, 6) external wrench on each palm (force [N], moment [N m], pelvis axes)."""
    return _palm_wrenches(residual, hands.jt_pinv, ARM_START)


@njit(cache=True)
def _palm_wrenches(residual, jt_pinv, arm_start):
    out = np.empty((2, 6))
    for h in range(2):
        out[h] = jt_pinv[h] @ residual[arm_start[h]:arm_start[h] + 7]
    return out
