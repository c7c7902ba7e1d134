"""Joint impedance expert with gravity compensation.

    tau = Kq (q_d - q) + Dq (dq_d - dq) + tau_gravity(q)

With Kq = 0 the arm floats (gravity compensated) and can be pushed around freely.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hmc_app.control.validation import non_negative, per_joint
from hmc_app.robot.g1_constants import COMPLIANT_DAMPING, COMPLIANT_STIFFNESS, UPPER_BODY_JOINTS

__all__ = ["JointImpedanceProfile", "joint_impedance_torque", "COMPLIANT_STIFFNESS", "COMPLIANT_DAMPING"]

_N = len(UPPER_BODY_JOINTS)


@dataclass(frozen=True)
class JointImpedanceProfile:
    """stiffness [N m/rad] and damping [N m s/rad] per upper-body joint (17)."""

    stiffness: np.ndarray = field(default_factory=lambda: COMPLIANT_STIFFNESS)
    damping: np.ndarray = field(default_factory=lambda: COMPLIANT_DAMPING)

    def __post_init__(self) -> None:
        object.__setattr__(self, "stiffness", non_negative("JointImpedanceProfile", "stiffness", self.stiffness, (_N,)))
        object.__setattr__(self, "damping", non_negative("JointImpedanceProfile", "damping", self.damping, (_N,)))

    @classmethod
    def from_joints(
        cls, stiffness: dict[str, float] | None = None, damping: dict[str, float] | None = None
    ) -> JointImpedanceProfile:
        return cls(
            per_joint("JointImpedanceProfile", "stiffness", stiffness or {}, UPPER_BODY_JOINTS, COMPLIANT_STIFFNESS),
            per_joint("JointImpedanceProfile", "damping", damping or {}, UPPER_BODY_JOINTS, COMPLIANT_DAMPING),
        )

    def gains(self) -> dict[str, np.ndarray]:
        return {"stiffness": self.stiffness, "damping": self.damping}


@njit(cache=True)
def joint_impedance_torque(out, q, dq, q_d, dq_d, tau_gravity, stiffness, damping):
    """out = the impedance torque [N m] for the 17 upper-body joints."""
    for i in range(q.shape[0]):
        out[i] = stiffness[i] * (q_d[i] - q[i]) + damping[i] * (dq_d[i] - dq[i]) + tau_gravity[i]
