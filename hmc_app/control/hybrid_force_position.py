"""Hybrid force-position expert, per hand, with gravity compensation.

The user sets a task frame (rotation R_t, pelvis frame) and, per task axis, whether it is
force-controlled (s_i = 1) or position-controlled (s_i = 0):

    S_f = R_t diag(s) R_t^T,     S_p = I - S_f                 (translational selection)
    f_cmd = f_d + kf (f_d - f) + ki  integral (f_d - f) dt      (force law along S_f)
    w_lin = S_p (Kx e_p + Dx (v_d - v)) + S_f (f_cmd - Df v)
    w_rot = Kr e_r + Dr (w_d - w)
    tau   = J^T [w_lin, w_rot] + tau_gravity(q)  (+ the waist hold and null-space posture of the
            Cartesian expert)

f is the force the palm exerts on the environment, from the sensorless estimator; f_d the
set-point in the task frame [N]. The paper writes the force term as S_f (f_d - f); here
f_d is fed forward and the error closes the loop through a proportional gain kf [-] and an
integral gain ki [1/s] (clamped to +/- `integral_limit` [N] against wind-up, integrated only
while the expert is in use), so the steady-state force matches the set-point rather than
settling at half of it. Df [N s/m] damps motion along the force axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hmc_app.control.cartesian_impedance import JOINT_DAMPING, default_cartesian_damping
from hmc_app.control.validation import as_vector, non_negative
from hmc_app.errors import ConfigError

__all__ = ["HybridForcePositionProfile", "HybridForceState", "hybrid_torque"]

_DEFAULT_K = np.array([500.0, 500.0, 500.0, 10.0, 10.0, 10.0])


@dataclass(frozen=True)
class HybridForcePositionProfile:
    """Per hand (left, right): task_frame (2, 3, 3) rotation in the pelvis frame;
    force_selection (2, 3) in {0, 1} per task axis; force (2, 3) set-point in the task frame
    [N]; stiffness, damping (2, 6) for the position-controlled axes and the rotation;
    force_gain kf [-], force_integral_gain ki [1/s], force_damping Df [N s/m],
    integral_limit [N]; waist_stiffness/damping (3,) as in the Cartesian expert."""

    task_frame: np.ndarray = field(default_factory=lambda: np.tile(np.eye(3), (2, 1, 1)))
    force_selection: np.ndarray = field(default_factory=lambda: np.tile([0.0, 0.0, 1.0], (2, 1)))
    force: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    stiffness: np.ndarray = field(default_factory=lambda: np.tile(_DEFAULT_K, (2, 1)))
    damping: np.ndarray = field(default_factory=lambda: np.tile(default_cartesian_damping(_DEFAULT_K), (2, 1)))
    force_gain: float = 0.3
    force_integral_gain: float = 4.0
    force_damping: float = 20.0
    integral_limit: float = 30.0
    waist_stiffness: np.ndarray = field(default_factory=lambda: np.full(3, 200.0))
    waist_damping: np.ndarray = field(default_factory=lambda: np.full(3, 5.0))
    nullspace_stiffness: np.ndarray = field(default_factory=lambda: np.full(7, 2.0))
    nullspace_damping: np.ndarray = field(default_factory=lambda: np.full(7, 0.1))
    joint_damping: np.ndarray = field(default_factory=lambda: JOINT_DAMPING.copy())

    def __post_init__(self) -> None:
        owner = "HybridForcePositionProfile"
        frame = as_vector(owner, "task_frame", self.task_frame, (2, 3, 3))
        for h in range(2):
            if np.abs(frame[h] @ frame[h].T - np.eye(3)).max() > 1e-5 or np.linalg.det(frame[h]) < 0:
                raise ConfigError(f"{owner}.task_frame[{h}] is not a rotation matrix (its axes must be unit and orthogonal)")
        sel = as_vector(owner, "force_selection", self.force_selection, (2, 3))
        if not np.isin(sel, (0.0, 1.0)).all():
            raise ConfigError(f"{owner}.force_selection must hold 0 or 1 per task axis")
        object.__setattr__(self, "task_frame", frame)
        object.__setattr__(self, "force_selection", sel)
        object.__setattr__(self, "force", as_vector(owner, "force", self.force, (2, 3)))
        for name, shape in (("stiffness", (2, 6)), ("damping", (2, 6)), ("waist_stiffness", (3,)), ("waist_damping", (3,)),
                            ("nullspace_stiffness", (7,)), ("nullspace_damping", (7,))):
            object.__setattr__(self, name, non_negative(owner, name, getattr(self, name), shape))
        for name in ("force_gain", "force_integral_gain", "force_damping", "integral_limit"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"{owner}.{name} must be a non-negative number")

    @classmethod
    def pressing(cls, hand: str, axis, force: float, **kw) -> "HybridForcePositionProfile":
        """Push with `force` [N] along the unit `axis` (pelvis frame) with one hand; the
        other hand and the remaining axes hold position."""
        axis = np.asarray(axis, dtype=float)
        if abs(np.linalg.norm(axis) - 1) > 1e-6:
            raise ConfigError("HybridForcePositionProfile.axis must be a unit vector")
        # A task frame whose z axis is `axis`.
        helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
        x = np.cross(helper, axis)
        x /= np.linalg.norm(x)
        frame = np.column_stack([x, np.cross(axis, x), axis])
        h = {"left": 0, "right": 1}[hand]
        frames = np.tile(np.eye(3), (2, 1, 1))
        frames[h] = frame
        sel = np.zeros((2, 3))
        sel[h, 2] = 1.0
        f = np.zeros((2, 3))
        f[h, 2] = force
        return cls(task_frame=frames, force_selection=sel, force=f, **kw)

    def gains(self) -> dict[str, np.ndarray]:
        out = {n: np.asarray(getattr(self, n), dtype=float) for n in
               ("task_frame", "force_selection", "force", "stiffness", "damping", "waist_stiffness", "waist_damping",
                "nullspace_stiffness", "nullspace_damping", "joint_damping")}
        out["scalars"] = np.array([self.force_gain, self.force_integral_gain, self.force_damping, self.integral_limit],
                                  dtype=float)
        return out


class HybridForceState:
    """The force integrator of each hand, [N s]."""

    def __init__(self) -> None:
        self.integral = np.zeros((2, 3))

    def reset(self) -> None:
        self.integral[:] = 0.0


@njit(cache=True)
def hybrid_torque(q, dq, q_d, palm_velocity, tau_gravity, jacobian, twist, nullspace, error, arm_start, palm_force,
                  task_frame, force_selection, force, stiffness, damping, scalars, waist_stiffness, waist_damping,
                  nullspace_stiffness, nullspace_damping, joint_damping, integral, dt, active):
    """Torque [N m] for the 17 upper-body joints. palm_force (2, 3): estimated force each
    palm exerts on the environment, pelvis frame [N]. scalars: (force_gain, force_integral_gain,
    force_damping, integral_limit). integral (2, 3) is updated in place while `active`."""
    kf, ki, df, limit = scalars[0], scalars[1], scalars[2], scalars[3]
    bound = limit / max(ki, 1e-9)
    tau = tau_gravity.copy()
    tau[:3] += waist_stiffness * (q_d[:3] - q[:3]) - waist_damping * dq[:3]
    eye3 = np.eye(3)
    for h in range(2):
        c0 = arm_start[h]
        frame = task_frame[h]
        s_f = (frame * force_selection[h]) @ frame.T  # R diag(s) R^T
        s_p = eye3 - s_f
        f_d = frame @ force[h]
        force_error = s_f @ (f_d - palm_force[h])
        if active:
            for k in range(3):
                integral[h, k] = min(max(integral[h, k] + force_error[k] * dt, -bound), bound)
        dv = palm_velocity[h] - twist[h]
        f_cmd = f_d + kf * force_error + ki * (s_f @ integral[h])
        position_part = stiffness[h, :3] * error[h, :3] + damping[h, :3] * dv[:3]
        wrench = np.empty(6)
        wrench[:3] = s_p @ position_part + s_f @ (f_cmd - df * twist[h, :3])
        wrench[3:] = stiffness[h, 3:] * error[h, 3:] + damping[h, 3:] * dv[3:]
        dqa = dq[c0:c0 + 7]
        posture = nullspace_stiffness * (q_d[c0:c0 + 7] - q[c0:c0 + 7]) - nullspace_damping * dqa
        tau[c0:c0 + 7] += jacobian[h].T @ wrench + nullspace[h] @ posture - joint_damping * dqa
    return tau
