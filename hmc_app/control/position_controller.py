"""Joint position expert: a PD on joint angles (the paper's "pure position" controller).

    tau = Kp (q_d - q) + Dp (dq_d - dq)

No gravity compensation: a stiff PD rejects gravity by stiffness, which is what makes
position control stiff, and what makes it press hard when its target is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hmc_app.control.validation import non_negative, per_joint
from hmc_app.robot.g1_constants import STIFF_KD, STIFF_KP, UPPER_BODY_JOINTS

__all__ = ["PositionProfile", "position_torque", "sag_precompensated", "STIFF_KP", "STIFF_KD"]

_N = len(UPPER_BODY_JOINTS)


@dataclass(frozen=True)
class PositionProfile:
    """kp [N m/rad] and kd [N m s/rad] per upper-body joint (17, `UPPER_BODY_JOINTS` order)."""

    kp: np.ndarray = field(default_factory=lambda: STIFF_KP)
    kd: np.ndarray = field(default_factory=lambda: STIFF_KD)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kp", non_negative("PositionProfile", "kp", self.kp, (_N,)))
        object.__setattr__(self, "kd", non_negative("PositionProfile", "kd", self.kd, (_N,)))

    @classmethod
    def from_joints(cls, kp: dict[str, float] | None = None, kd: dict[str, float] | None = None) -> PositionProfile:
        """Defaults with some joints overridden by name; unknown names raise `ConfigError`."""
        return cls(
            per_joint("PositionProfile", "kp", kp or {}, UPPER_BODY_JOINTS, STIFF_KP),
            per_joint("PositionProfile", "kd", kd or {}, UPPER_BODY_JOINTS, STIFF_KD),
        )

    def gains(self) -> dict[str, np.ndarray]:
        return {"kp": self.kp, "kd": self.kd}


@njit(cache=True)
def position_torque(out, q, dq, q_d, dq_d, kp, kd):
    """out = the PD torque [N m] for the 17 upper-body joints."""
    for i in range(q.shape[0]):
        out[i] = kp[i] * (q_d[i] - q[i]) + kd[i] * (dq_d[i] - dq[i])


def sag_precompensated(
    q_d: np.ndarray, tau_gravity: np.ndarray, g_position: float, g_joint: float, kp: np.ndarray, kq: np.ndarray
) -> np.ndarray:
    """Joint targets [rad] that put the arm where `q_d` means under a blend with the position
    expert, which has no gravity term. With blend weights g the joint-space experts settle
    where (g_p Kp + g_j Kq) (q_cmd - q) = g_p tau_g, so

        q_cmd = q_d + g_p tau_g(q_d) / (g_p Kp + g_j Kq)

    lands the joints at q_d (tau_g [N m] from the robot's model at q_d; kp, kq [N m/rad]
    the position and joint-impedance stiffness). An operator interface's correction, not
    the controller's: the page and the scripted experts apply it to what they send."""
    if g_position <= 1e-4:
        return np.asarray(q_d, dtype=float)
    k_eff = g_position * np.asarray(kp) + g_joint * np.asarray(kq)
    return q_d + g_position * np.asarray(tau_gravity) / np.maximum(k_eff, 1e-6)
