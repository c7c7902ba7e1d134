"""Cartesian impedance expert, per hand, with gravity compensation and a null-space posture.

For each hand with palm pose error e = (p_d - p, log(R_d R^T)) and palm twist v = J dq:

    w        = Kx e + Dx (v_d - v)                                 (6-D wrench at the palm)
    tau_arm  = J^T w + (I - J^T J^T#) (Kn (q_d - q) - Dn dq) - Dj dq   (7 arm joints)
    tau_waist = Kw (q_d - q) - Dw dq                               (waist holds its posture)
    tau      = [tau_waist, tau_left, tau_right] + tau_gravity(q)

J^T# = (J J^T + lambda^2 I)^-1 J (lambda^2 = 1e-6) is the damped pseudo-inverse of J^T, so the posture term
acts only in the arm's null space (the 7th degree of freedom, the elbow swivel) and
does not disturb the palm; Dj is a light joint damping. Units: Kx translational [N/m], rotational [N m/rad]; Dx [N s/m],
[N m s/rad]; Kn, Kw [N m/rad]; Dn, Dw [N m s/rad].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hmc_app.control.validation import non_negative
from hmc_app.robot.g1_constants import ARM_JOINT_DAMPING

__all__ = [
    "CartesianImpedanceProfile",
    "cartesian_impedance_torque",
    "arm_torque_into",
    "default_cartesian_damping",
    "JOINT_DAMPING",
]


def default_cartesian_damping(stiffness: np.ndarray) -> np.ndarray:
    """Near-critical damping for an effective palm mass of about 1 kg (translation) and
    0.01 kg m^2 (rotation): D = 2 sqrt(K m)."""
    mass = np.array([1.0, 1.0, 1.0, 0.01, 0.01, 0.01])
    return 2.0 * np.sqrt(np.asarray(stiffness) * mass)


_DEFAULT_K = np.array([300.0, 300.0, 300.0, 10.0, 10.0, 10.0])
#: Light joint damping of each arm (`g1_constants.ARM_JOINT_DAMPING`).
JOINT_DAMPING = ARM_JOINT_DAMPING


@dataclass(frozen=True)
class CartesianImpedanceProfile:
    """stiffness, damping: (2, 6) per hand (left, right), translation then rotation.
    nullspace_stiffness, nullspace_damping, joint_damping: per arm joint (7,), both arms.
    waist_stiffness, waist_damping: (3,)."""

    stiffness: np.ndarray = field(default_factory=lambda: np.tile(_DEFAULT_K, (2, 1)))
    damping: np.ndarray = field(default_factory=lambda: np.tile(default_cartesian_damping(_DEFAULT_K), (2, 1)))
    nullspace_stiffness: np.ndarray = field(default_factory=lambda: np.full(7, 2.0))
    nullspace_damping: np.ndarray = field(default_factory=lambda: np.full(7, 0.1))
    joint_damping: np.ndarray = field(default_factory=lambda: JOINT_DAMPING.copy())
    waist_stiffness: np.ndarray = field(default_factory=lambda: np.full(3, 200.0))
    waist_damping: np.ndarray = field(default_factory=lambda: np.full(3, 5.0))

    def __post_init__(self) -> None:
        for name, shape in (
            ("stiffness", (2, 6)),
            ("damping", (2, 6)),
            ("nullspace_stiffness", (7,)),
            ("nullspace_damping", (7,)),
            ("joint_damping", (7,)),
            ("waist_stiffness", (3,)),
            ("waist_damping", (3,)),
        ):
            object.__setattr__(self, name, non_negative("CartesianImpedanceProfile", name, getattr(self, name), shape))

    @classmethod
    def uniform(cls, translational: float, rotational: float = 10.0, **kw) -> CartesianImpedanceProfile:
        """Same stiffness on all axes of both hands, damping near-critical."""
        k = np.array([translational] * 3 + [rotational] * 3)
        return cls(stiffness=np.tile(k, (2, 1)), damping=np.tile(default_cartesian_damping(k), (2, 1)), **kw)

    def gains(self) -> dict[str, np.ndarray]:
        return {
            n: getattr(self, n)
            for n in (
                "stiffness",
                "damping",
                "nullspace_stiffness",
                "nullspace_damping",
                "joint_damping",
                "waist_stiffness",
                "waist_damping",
            )
        }


@njit(cache=True)
def arm_torque_into(
    out, c0, q, dq, q_d, jacobian, wrench, nullspace, nullspace_stiffness, nullspace_damping, joint_damping, posture
):
    """out[c0:c0 + 7] += J^T wrench + N (Kn (q_d - q) - Dn dq) - Dj dq for one arm
    (posture: (7,) scratch)."""
    for k in range(7):
        posture[k] = nullspace_stiffness[k] * (q_d[c0 + k] - q[c0 + k]) - nullspace_damping[k] * dq[c0 + k]
    for k in range(7):
        out[c0 + k] -= joint_damping[k] * dq[c0 + k]
    for r in range(6):
        for k in range(7):
            out[c0 + k] += jacobian[r, k] * wrench[r]
    for c in range(7):
        for k in range(7):
            out[c0 + k] += nullspace[k, c] * posture[c]


@njit(cache=True)
def cartesian_impedance_torque(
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
    stiffness,
    damping,
    nullspace_stiffness,
    nullspace_damping,
    joint_damping,
    waist_stiffness,
    waist_damping,
    work,
):
    """out = the torque [N m] for the 17 upper-body joints, from this tick's palm terms
    (`HandKinematics`: Jacobian, twist, null-space projector, pose error). work: (2, 7) scratch."""
    for i in range(q.shape[0]):
        out[i] = tau_gravity[i]
    for i in range(3):
        out[i] += waist_stiffness[i] * (q_d[i] - q[i]) - waist_damping[i] * dq[i]
    wrench = work[0, :6]
    for h in range(2):
        for r in range(6):
            wrench[r] = stiffness[h, r] * error[h, r] + damping[h, r] * (palm_velocity[h, r] - twist[h, r])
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
            work[1],
        )
