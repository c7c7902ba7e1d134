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

from hmc_app.control.cartesian_impedance import JOINT_DAMPING, arm_torque_into, default_cartesian_damping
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
                raise ConfigError(
                    f"{owner}.task_frame[{h}] is not a rotation matrix (its axes must be unit and orthogonal)"
                )
        sel = as_vector(owner, "force_selection", self.force_selection, (2, 3))
        if not np.isin(sel, (0.0, 1.0)).all():
            raise ConfigError(f"{owner}.force_selection must hold 0 or 1 per task axis")
        object.__setattr__(self, "task_frame", frame)
        object.__setattr__(self, "force_selection", sel)
        object.__setattr__(self, "force", as_vector(owner, "force", self.force, (2, 3)))
        for name, shape in (
            ("stiffness", (2, 6)),
            ("damping", (2, 6)),
            ("waist_stiffness", (3,)),
            ("waist_damping", (3,)),
            ("nullspace_stiffness", (7,)),
            ("nullspace_damping", (7,)),
            ("joint_damping", (7,)),
        ):
            object.__setattr__(self, name, non_negative(owner, name, getattr(self, name), shape))
        for name in ("force_gain", "force_integral_gain", "force_damping", "integral_limit"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"{owner}.{name} must be a non-negative number")

    @classmethod
    def pressing(cls, hand: str, axis, force: float, **kw) -> HybridForcePositionProfile:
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
        out = {
            n: np.asarray(getattr(self, n), dtype=float)
            for n in (
                "task_frame",
                "force_selection",
                "force",
                "stiffness",
                "damping",
                "waist_stiffness",
                "waist_damping",
                "nullspace_stiffness",
                "nullspace_damping",
                "joint_damping",
            )
        }
        out["scalars"] = np.array(
            [self.force_gain, self.force_integral_gain, self.force_damping, self.integral_limit], dtype=float
        )
        return out


class HybridForceState:
    """The force integrator of each hand, [N s]."""

    def __init__(self) -> None:
        self.integral = np.zeros((2, 3))

    def reset(self) -> None:
        self.integral[:] = 0.0


@njit(cache=True)
def hybrid_torque(
    out,
    q,
    dq,
    q_d,
    palm_velocity,
    tau_gravity,
    jacobian,
    twist,
    nullspace,
    error,
    arm_start,
    palm_force,
    task_frame,
    force_selection,
    force,
    stiffness,
    damping,
    scalars,
    waist_stiffness,
    waist_damping,
    nullspace_stiffness,
    nullspace_damping,
    joint_damping,
    integral,
    dt,
    active,
    work,
):
    """out = the torque [N m] for the 17 upper-body joints. palm_force (2, 3): estimated
    force each palm exerts on the environment, pelvis frame [N]. scalars: (force_gain,
    force_integral_gain, force_damping, integral_limit). integral (2, 3) is updated in place
    while `active`. work: (7, 7) scratch."""
    kf, ki, df, limit = scalars[0], scalars[1], scalars[2], scalars[3]
    bound = limit / max(ki, 1e-9)
    for i in range(q.shape[0]):
        out[i] = tau_gravity[i]
    for i in range(3):
        out[i] += waist_stiffness[i] * (q_d[i] - q[i]) - waist_damping[i] * dq[i]
    s_f = work[0:3, :3]
    wrench = work[3, :6]
    f_d = work[4, :3]
    force_error = work[4, 3:6]
    f_cmd = work[5, :3]
    position_part = work[5, 3:6]
    for h in range(2):
        frame = task_frame[h]
        for a in range(3):  # S_f = R diag(s) R^T, f_d = R force
            acc = 0.0
            for b in range(3):
                s_f[a, b] = (
                    frame[a, 0] * force_selection[h, 0] * frame[b, 0]
                    + frame[a, 1] * force_selection[h, 1] * frame[b, 1]
                    + frame[a, 2] * force_selection[h, 2] * frame[b, 2]
                )
                acc += frame[a, b] * force[h, b]
            f_d[a] = acc
        for a in range(3):
            acc = 0.0
            for b in range(3):
                acc += s_f[a, b] * (f_d[b] - palm_force[h, b])
            force_error[a] = acc
        if active:
            for k in range(3):
                integral[h, k] = min(max(integral[h, k] + force_error[k] * dt, -bound), bound)
        for a in range(3):
            acc = 0.0
            for b in range(3):
                acc += s_f[a, b] * integral[h, b]
            f_cmd[a] = f_d[a] + kf * force_error[a] + ki * acc
            position_part[a] = stiffness[h, a] * error[h, a] + damping[h, a] * (palm_velocity[h, a] - twist[h, a])
        for a in range(3):  # S_p = I - S_f
            acc = position_part[a]
            for b in range(3):
                acc += s_f[a, b] * (f_cmd[b] - df * twist[h, b] - position_part[b])
            wrench[a] = acc
        for a in range(3, 6):
            wrench[a] = stiffness[h, a] * error[h, a] + damping[h, a] * (palm_velocity[h, a] - twist[h, a])
        arm_torque_into(
            out,
            arm_start[h],
            q,
            dq,
            q_d,
            jacobian[h],
            wrench,
            nullspace[h],
            nullspace_stiffness,
            nullspace_damping,
            joint_damping,
            work[6],
        )
