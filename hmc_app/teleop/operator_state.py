"""What the operators have set on the page: hand and head targets, mode and blend, profiles,
whole-body command. One `OperatorState` per app, shared by every tab (thread-safe).

Blend: `set_mode(name)` starts a transition from the current weights to that expert's
one-hot over `transition_time` [s], along a smoothstep s(u) = 3u^2 - 2u^3 so the weight
rate is zero at both ends; `set_direct_weights(w)` overrides the modes with explicit
weights (normalised onto the simplex). The controller filters the weights once more
(50 ms), and its torque-rate limit bounds any step.

Profiles from the sliders, per hand (0 left, 1 right):
* joint impedance: the arm's default compliant stiffness/damping times a scale [-];
* Cartesian impedance and the hybrid expert's position axes: translational stiffness
  [N/m] and damping [N s/m] (rotation keeps the defaults);
* hybrid: a force set-point [N] along a pelvis-frame axis (+x, -x, +y, -y, +z, -z). An axis is
  force-controlled only while its set-point is non-zero; with zero force the hybrid expert
  holds position on every axis (like Cartesian impedance with its stiffer default).
"""

from __future__ import annotations

import threading

import numpy as np

from hmc_app.control import (
    EXPERTS,
    CartesianImpedanceProfile,
    ExpertProfiles,
    HybridForcePositionProfile,
    JointImpedanceProfile,
    check_weights,
)
from hmc_app.control.cartesian_impedance import default_cartesian_damping
from hmc_app.control.hand_kinematics import ARM_INDEX
from hmc_app.control.joint_impedance import COMPLIANT_DAMPING, COMPLIANT_STIFFNESS
from hmc_app.errors import ConfigError
from hmc_app.sim.whole_body import BASE_HEIGHT_RANGE, WholeBodyCommand

__all__ = ["OperatorState", "FORCE_AXES", "MODES"]

MODES: tuple[str, ...] = EXPERTS
FORCE_AXES: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "+z": (0.0, 0.0, 1.0),
    "-z": (0.0, 0.0, -1.0),
}
_ROT_K = 10.0


def _frame_with_z(axis: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, axis)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])


class OperatorState:
    """All operator inputs; every setter validates and is thread-safe."""

    def __init__(self, whole_body: WholeBodyCommand | None = None) -> None:
        self._lock = threading.RLock()
        self.hand_position = np.zeros((2, 3))  # world frame [m]
        self.hand_rotation = np.tile(np.eye(3), (2, 1, 1))
        self.hands_valid = False
        self.mode = "joint_impedance"
        self.transition_time = 1.0
        self.direct = False
        self.weights = np.array([0.0, 1.0, 0.0, 0.0])
        self._w_from = self.weights.copy()
        self._w_to = self.weights.copy()
        self._progress = 1.0
        self.joint_stiffness_scale = np.ones(2)
        self.joint_damping_scale = np.ones(2)
        self.cartesian_stiffness = np.full(2, 300.0)
        self.cartesian_damping = np.full(2, float(default_cartesian_damping(300.0 * np.ones(1))[0]))
        self.force = np.zeros(2)
        self.force_axis = ["-z", "-z"]
        wb = whole_body or WholeBodyCommand()
        self.base_height = wb.base_height
        self.base_velocity = np.array([wb.vx, wb.vy, wb.yaw_rate])
        self.waist_rpy = np.array([wb.waist_roll, wb.waist_pitch, wb.waist_yaw])
        self.version = 0  # bumped on every change, so views know when to refresh

    # -- targets -----------------------------------------------------------------------------
    def set_hand_target(self, hand: int, position, rotation) -> None:
        """World-frame palm target for hand 0 (left) or 1 (right): position (3,) [m], rotation (3, 3)."""
        p = np.asarray(position, dtype=float)
        r = np.asarray(rotation, dtype=float)
        if (
            hand not in (0, 1)
            or p.shape != (3,)
            or r.shape != (3, 3)
            or not (np.isfinite(p).all() and np.isfinite(r).all())
        ):
            raise ConfigError("set_hand_target takes hand 0/1, a finite position (3,) and rotation (3, 3)")
        u, _, vt = np.linalg.svd(r)
        with self._lock:
            self.hand_position[hand] = p
            self.hand_rotation[hand] = u @ vt
            self.hands_valid = True
            self.version += 1

    def hand_targets(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            return self.hand_position.copy(), self.hand_rotation.copy()

    # -- blend -------------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ConfigError(f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        with self._lock:
            self.mode = mode
            self.direct = False
            self._w_from = self.weights.copy()
            self._w_to = np.eye(len(MODES))[MODES.index(mode)]
            self._progress = 0.0 if self.transition_time > 0 else 1.0
            if self._progress >= 1.0:
                self.weights = self._w_to.copy()
            self.version += 1

    def set_transition_time(self, seconds: float) -> None:
        seconds = float(seconds)
        if not np.isfinite(seconds) or not 0.0 <= seconds <= 30.0:
            raise ConfigError("transition time must be in [0, 30] s")
        with self._lock:
            self.transition_time = seconds

    def set_direct_weights(self, weights) -> None:
        w = np.clip(np.asarray(weights, dtype=float), 0.0, None)
        if w.shape != (len(MODES),) or not np.isfinite(w).all() or w.sum() <= 0:
            raise ConfigError("direct weights need 4 finite non-negative entries, not all zero")
        with self._lock:
            self.direct = True
            self.weights = check_weights(w / w.sum())
            self._w_to = self.weights.copy()
            self._progress = 1.0
            self.mode = MODES[int(np.argmax(self.weights))]
            self.version += 1

    def hold_weights(self, weights) -> None:
        """Set the current weights without a transition (resume after a reconnect)."""
        with self._lock:
            self.weights = check_weights(weights)
            self._w_from = self.weights.copy()
            self._w_to = self.weights.copy()
            self._progress = 1.0

    def advance(self, dt: float) -> np.ndarray:
        """Move the blend on by `dt` [s]; the weights now."""
        with self._lock:
            if self._progress < 1.0:
                self._progress = min(1.0, self._progress + dt / max(self.transition_time, 1e-9))
                u = self._progress
                s = u * u * (3.0 - 2.0 * u)
                self.weights = check_weights(self._w_from + s * (self._w_to - self._w_from))
            return self.weights.copy()

    @property
    def modality(self) -> int:
        """The expert the operator chose (index into EXPERTS)."""
        with self._lock:
            return int(np.argmax(self._w_to))

    # -- profiles ----------------------------------------------------------------------------
    def set_joint_gains(
        self, hand: int, *, stiffness_scale: float | None = None, damping_scale: float | None = None
    ) -> None:
        with self._lock:
            if stiffness_scale is not None:
                self.joint_stiffness_scale[hand] = _checked(stiffness_scale, 0.0, 5.0, "joint stiffness scale")
            if damping_scale is not None:
                self.joint_damping_scale[hand] = _checked(damping_scale, 0.0, 5.0, "joint damping scale")
            self.version += 1

    def set_cartesian_gains(self, hand: int, *, stiffness: float | None = None, damping: float | None = None) -> None:
        with self._lock:
            if stiffness is not None:
                self.cartesian_stiffness[hand] = _checked(stiffness, 0.0, 3000.0, "Cartesian stiffness [N/m]")
            if damping is not None:
                self.cartesian_damping[hand] = _checked(damping, 0.0, 300.0, "Cartesian damping [N s/m]")
            self.version += 1

    def set_force(self, hand: int, force: float | None = None, axis: str | None = None) -> None:
        with self._lock:
            if force is not None:
                self.force[hand] = _checked(force, 0.0, 60.0, "force set-point [N]")
            if axis is not None:
                if axis not in FORCE_AXES:
                    raise ConfigError(f"force axis must be one of {', '.join(FORCE_AXES)}")
                self.force_axis[hand] = axis
            self.version += 1

    def profiles(self) -> ExpertProfiles:
        with self._lock:
            ks = COMPLIANT_STIFFNESS.copy()
            kd = COMPLIANT_DAMPING.copy()
            for h in range(2):
                ks[ARM_INDEX[h]] *= self.joint_stiffness_scale[h]
                kd[ARM_INDEX[h]] *= self.joint_damping_scale[h]
            rot_d = float(default_cartesian_damping(np.array([0, 0, 0, _ROT_K, 0, 0]))[3])
            k = np.array([[kx] * 3 + [_ROT_K] * 3 for kx in self.cartesian_stiffness])
            d = np.array([[dx] * 3 + [rot_d] * 3 for dx in self.cartesian_damping])
            frames = np.tile(np.eye(3), (2, 1, 1))
            sel = np.zeros((2, 3))
            f = np.zeros((2, 3))
            for h in range(2):
                if self.force[h] > 0:
                    frames[h] = _frame_with_z(np.array(FORCE_AXES[self.force_axis[h]]))
                    sel[h, 2] = 1.0
                    f[h, 2] = self.force[h]
            return ExpertProfiles(
                joint_impedance=JointImpedanceProfile(ks, kd),
                cartesian_impedance=CartesianImpedanceProfile(stiffness=k, damping=d),
                hybrid=HybridForcePositionProfile(
                    task_frame=frames, force_selection=sel, force=f, stiffness=k, damping=d
                ),
            )

    # -- whole body --------------------------------------------------------------------------
    def set_whole_body(
        self,
        *,
        base_height: float | None = None,
        vx: float | None = None,
        vy: float | None = None,
        yaw_rate: float | None = None,
        waist_rpy=None,
    ) -> None:
        with self._lock:
            if base_height is not None:
                self.base_height = _checked(base_height, *BASE_HEIGHT_RANGE, "base height [m]")
            for i, v in enumerate((vx, vy, yaw_rate)):
                if v is not None:
                    self.base_velocity[i] = _checked(v, -0.5 if i < 2 else -1.0, 0.5 if i < 2 else 1.0, "base velocity")
            if waist_rpy is not None:
                rpy = np.asarray(waist_rpy, dtype=float)
                self.waist_rpy = np.clip(rpy, [-0.52, -0.52, -2.6], [0.52, 0.52, 2.6])
            self.version += 1

    def whole_body(self) -> WholeBodyCommand:
        with self._lock:
            vx, vy, wz = self.base_velocity
            r, p, y = self.waist_rpy
            return WholeBodyCommand(
                float(vx), float(vy), float(wz), float(self.base_height), float(r), float(p), float(y)
            )


def _checked(value: float, lo: float, hi: float, what: str) -> float:
    v = float(value)
    if not np.isfinite(v) or not lo <= v <= hi:
        raise ConfigError(f"{what} must be in [{lo}, {hi}], got {value}")
    return v
