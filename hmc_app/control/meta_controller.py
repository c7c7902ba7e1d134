"""HMC-Controller: the four experts blended in torque space, filtered, and made safe.

Every tick, from `RobotState` and the robot-side model only:

1. the robot-side model's terms for this state (palm poses and Jacobians, gravity torque,
   generalized momentum M dq and C^T dq; `hmc_app.control.rigid_body`), the palm terms
   (`hand_kinematics`), the momentum observer and the palm wrenches;
2. each expert computes its torque for the same tick: tau_i (position, joint impedance,
   Cartesian impedance, hybrid force-position);
3. blend: tau = sum_i g_i tau_i with g on the simplex (or, in hard-switch mode, the one-hot
   argmax of g);
4. low-pass: first-order IIR with cutoff `torque_cutoff_hz` (default 60 Hz at 500 Hz,
   alpha = 1 - exp(-2 pi f_c dt)), which removes the chatter of mixed gains but adds
   only ~2.7 ms of lag in the loop;
5. safety, in this order: non-finite guard (a non-finite entry keeps the last sent torque
   and is reported), per-motor torque clamp, torque-rate limit relative to the last sent
   torque (default 1000 N m/s, as libfranka; 2 N m per 2 ms tick).

A reading with a non-finite joint state or IMU repeats the last sent torque for that tick
(nothing can be computed from it) and is reported as non-finite in the status.

The whole tick, steps 1-5, is one numba-compiled call (`_tick`) on arrays bound once at
construction (`_TickState`), so the Python side of a tick is a few attribute reads, that
call, and building the command and the status. Step 1 evaluates the model's
`RobotModel.kinematic_tree()` in that call rather than through pinocchio's Python
bindings; `model` itself is not updated by the tick. The first call in a fresh checkout
compiles the kernels (some seconds, then cached on disk).

Profile values (stiffness, damping, force, selection) and the weights g pass through a
first-order filter with time constant `parameter_time_constant` (default 50 ms), so a slider
jump becomes a ramp rather than a torque step.

Output: the blended torque goes out as `MotorCommand.tau_ff` with kp = kd = 0. The position
expert is computed here too rather than through the SDK's native kp/kd: blending, filtering
and the rate limit then act on one torque, and a mode switch cannot bypass them. The one
exception is the damping fallback, which uses the SDK's native kd (tau = -kd dq +
tau_gravity): the motor driver evaluates it every cycle, so it stays stable on the light
wrists where a 500 Hz explicit kd of 8 would not.

Bumpless start: until the first command the controller holds the current posture and
palm poses with a stiff, gravity-compensated joint impedance, and the filter and rate
limiter start from the torque the motors are applying. Watchdog: if no
`set_command` arrives for `watchdog_timeout` (default 0.5 s of robot time), the controller
falls back to damping (kp = 0, kd = `damping_kd`, gravity compensation on) and says so in
its status; a joint moving so fast that kd |dq| would take its torque past the limit gets
the largest kd that keeps it at the limit (`damping_gains`), so the command's torque at the
state it was computed from stays within the limits in this mode too. The next command
resumes from the current state. `estop()` forces the same damping mode until `release()`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numba import njit, types
from numba.experimental import structref

from hmc_app.control.cartesian_impedance import CartesianImpedanceProfile, cartesian_impedance_torque
from hmc_app.control.force_estimator import (
    JOINT_WORK,
    LIMIT_BAND,
    OBSERVER_GAIN,
    MomentumObserver,
    apparent_gravity_into,
    joint_palm_wrenches_into,
    joint_prior,
    limit_weights_into,
    observer_step,
    palm_wrenches_into,
)
from hmc_app.control.hand_kinematics import (
    ARM_INDEX,
    ARM_START,
    HAND_WORK,
    LAMBDA2_ESTIMATOR,
    LAMBDA2_NULLSPACE,
    WAIST_COLUMNS,
    HandKinematics,
    hand_terms_one,
)
from hmc_app.control.hybrid_force_position import HybridForcePositionProfile, HybridForceState, hybrid_torque
from hmc_app.control.joint_impedance import JointImpedanceProfile, joint_impedance_torque
from hmc_app.control.position_controller import STIFF_KD, STIFF_KP, PositionProfile, position_torque
from hmc_app.control.rigid_body import (
    RigidBodyTerms,
    frame_jacobian_columns,
    frame_pose_jacobian,
    frame_support,
    gravity_in_pelvis,
    gravity_torque,
    rigid_body_terms,
)
from hmc_app.control.targets import ControlTargets
from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import IMU_IN_PELVIS, UPPER_BODY_JOINTS, torque_limits
from hmc_app.robot.robot_interface import MotorCommand, RobotState
from hmc_app.robot.robot_model import RobotModel
from hmc_app.vocabulary import (
    DEFAULT_PALM_WRENCH_SOLVE,
    EXPERTS,
    PALM_SITES,
    PALM_WRENCH_SOLVES,
    PalmEstimate,
    PalmWrenchSolve,
)

__all__ = [
    "EXPERTS",
    "ExpertProfiles",
    "MetaControllerConfig",
    "MetaController",
    "ControllerStatus",
    "ControllerMode",
    "PalmWrenchSolve",
    "PALM_WRENCH_SOLVES",
    "check_weights",
    "apply_safety",
    "damping_gains",
]

_N = len(UPPER_BODY_JOINTS)
_SIMPLEX_TOL = 1e-3


def check_weights(weights) -> np.ndarray:
    """Validate g: 4 finite entries on the simplex. A drift up to 1e-3 (negative entries or
    a sum off 1) is renormalised; anything else raises `ConfigError`."""
    g = np.asarray(weights, dtype=float)
    if g.shape != (len(EXPERTS),):
        raise ConfigError(f"weights must have {len(EXPERTS)} entries ({', '.join(EXPERTS)}), got shape {g.shape}")
    if not np.isfinite(g).all():
        raise ConfigError("weights must be finite")
    if g.min() < -_SIMPLEX_TOL or abs(g.sum() - 1.0) > _SIMPLEX_TOL:
        raise ConfigError(f"weights must lie on the simplex (non-negative, sum 1); got {np.round(g, 4).tolist()}")
    g = np.clip(g, 0.0, None)
    return g / g.sum()


#: What the controller is doing: "hold" (no command yet: the first posture, bumpless),
#: "active" (following commands), "damping: watchdog" (commands stopped), "damping: e-stop".
ControllerMode = Literal["hold", "active", "damping: watchdog", "damping: e-stop"]


@dataclass(frozen=True)
class ExpertProfiles:
    """One validated profile per expert."""

    position: PositionProfile = field(default_factory=PositionProfile)
    joint_impedance: JointImpedanceProfile = field(default_factory=JointImpedanceProfile)
    cartesian_impedance: CartesianImpedanceProfile = field(default_factory=CartesianImpedanceProfile)
    hybrid: HybridForcePositionProfile = field(default_factory=HybridForcePositionProfile)

    def gains(self) -> dict[str, dict[str, np.ndarray]]:
        return {name: getattr(self, name).gains() for name in EXPERTS}


@dataclass(frozen=True)
class MetaControllerConfig:
    """torque_cutoff_hz [Hz]; torque_rate_limit [N m/s]; watchdog_timeout [s];
    damping_kd [N m s/rad]; parameter_time_constant [s]; observer_gain [1/s];
    hard_switch: use the argmax expert only (baselines, ablation); palm_wrench_solve: how the
    observer residual becomes palm wrenches, "joint" (both palms from all 17 torques, the
    waist's included, with a force prior) or "arm" (each palm from its arm's 7, the solve of
    policies trained before the joint one; see `hmc_app.control.force_estimator`)."""

    torque_cutoff_hz: float = 60.0
    torque_rate_limit: float = 1000.0
    watchdog_timeout: float = 0.5
    damping_kd: float = 8.0
    parameter_time_constant: float = 0.05
    observer_gain: float = OBSERVER_GAIN
    hard_switch: bool = False
    palm_wrench_solve: PalmWrenchSolve = DEFAULT_PALM_WRENCH_SOLVE

    def __post_init__(self) -> None:
        PalmEstimate(self.palm_wrench_solve, self.observer_gain)  # refuses an unknown solve or a bad gain
        for name in ("torque_cutoff_hz", "torque_rate_limit", "watchdog_timeout", "damping_kd"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ConfigError(f"MetaControllerConfig.{name} must be positive")
        if not np.isfinite(self.parameter_time_constant) or self.parameter_time_constant < 0:
            raise ConfigError("MetaControllerConfig.parameter_time_constant must be >= 0")

    @property
    def estimate(self) -> PalmEstimate:
        """The palm-wrench estimate this configuration makes (solve and observer gain)."""
        return PalmEstimate(self.palm_wrench_solve, self.observer_gain)

    def reading(self, estimate: PalmEstimate) -> MetaControllerConfig:
        """This configuration making `estimate` (a policy's, a recording's)."""
        return dataclasses.replace(self, palm_wrench_solve=estimate.solve, observer_gain=float(estimate.observer_gain))


@dataclass(frozen=True)
class ControllerStatus:
    """mode: 'hold' (no command yet), 'active', 'damping: watchdog', 'damping: e-stop';
    weights: the filtered weights in use; saturated / rate_limited: per joint this tick;
    non_finite: a non-finite torque was caught this tick."""

    mode: ControllerMode
    weights: np.ndarray
    saturated: np.ndarray
    rate_limited: np.ndarray
    non_finite: bool


_HOLD_PROFILES = ExpertProfiles(joint_impedance=JointImpedanceProfile(stiffness=STIFF_KP, damping=STIFF_KD))


class _FlatGains:
    """All profile arrays in one buffer, so the parameter filter is one operation."""

    def __init__(self, nested: dict[str, dict[str, np.ndarray]]) -> None:
        self._layout = [(e, n, np.shape(v)) for e, d in nested.items() for n, v in d.items()]
        sizes = [int(np.prod(s)) for _, _, s in self._layout]
        self.values = np.zeros(sum(sizes))
        self.target = np.zeros(sum(sizes))
        self._slices = []
        start = 0
        for size in sizes:
            self._slices.append(slice(start, start + size))
            start += size
        self.views = {e: {} for e, _, _ in self._layout}
        for (e, n, shape), sl in zip(self._layout, self._slices):
            self.views[e][n] = self.values[sl].reshape(shape) if shape else self.values[sl].reshape(())
        self.set_target(nested)
        self.values[:] = self.target

    def set_target(self, nested: dict[str, dict[str, np.ndarray]]) -> None:
        for (e, n, _), sl in zip(self._layout, self._slices):
            self.target[sl] = np.ravel(nested[e][n])


# -- the compiled tick -------------------------------------------------------------------------
#
# Every array the tick reads or writes is bound once into one numba structref, so a tick is a
# single compiled call with six arguments: numba's dispatch cost grows with the number of
# arrays it unboxes (some 0.2 us each), and a tick has about fifty of them. The fields hold
# references to the controller's own numpy arrays (and the current targets' arrays), so
# in-place changes on either side are seen by the other.


@structref.register
class _TickStateType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(t)) for name, t in fields)


class _TickState(structref.StructRefProxy):
    """The arrays of one `MetaController`, as the compiled tick sees them."""


_TICK_FIELDS = (
    # the kinematic tree (`KinematicTree`) and the palms' columns
    "parent",
    "joint_rotation",
    "joint_translation",
    "axis",
    "mass",
    "lever",
    "inertia",
    "armature",
    "frame_joint",
    "frame_rotation",
    "frame_translation",
    "arm_index",
    "support",
    # rigid-body work and outputs (`RigidBodyTerms`)
    "rb_rotation",
    "rb_origin",
    "rb_axis",
    "rb_velocity",
    "rb_momentum",
    "rb_mass_moment",
    "rb_subtree_mass",
    "gravity",
    "momentum_gen",
    "coriolis_t_dq",
    "gravity_vector",
    "apparent_gravity",
    "root_w",
    "last_w",
    "imu_offset",
    "observer_gravity",
    # palm terms (`HandKinematics`) and the damping of the two pseudo-inverses
    "position",
    "rotation",
    "jacobian",
    "twist",
    "jt_pinv",
    "nullspace",
    "error",
    "lam_est",
    "lam_ns",
    # momentum observer and palm wrenches
    "residual",
    "obs_integral",
    "p0",
    "primed",
    "palm_wrench",
    "palm_force",
    "beta",
    # the joint wrench solve: each palm's waist columns, their support, the prior, scratch
    "waist_jacobian",
    "waist_support",
    "wrench_prior",
    "wrench_work",
    "joint_lower",
    "joint_upper",
    "row_weight",
    # targets (the current `ControlTargets`' arrays)
    "q_d",
    "dq_d",
    "palm_position",
    "palm_rotation",
    "palm_velocity",
    # filtered profile values (flat) and their targets, and per-expert views of the values
    "gains",
    "gains_target",
    "pos_gains",
    "ji_gains",
    "ca_gains",
    "hy_gains",
    # weights, experts, blend, filter, safety
    "weights",
    "weights_target",
    "weights_used",
    "expert_torques",
    "filtered_tau",
    "last_tau",
    "limits",
    "hy_integral",
    "arm_start",
    "params",
    # outputs: torque to send, (saturated, rate_limited) per joint; scratch
    "tau_out",
    "flags",
    "work",
    "hand_work",
)
structref.define_proxy(_TickState, _TickStateType, _TICK_FIELDS)


@njit(cache=True)
def _make_tick_state(*fields):
    """A `_TickState` of the arrays `fields`, in `_TICK_FIELDS` order (compiled and cached,
    unlike the proxy's own constructor)."""
    return _TickState(*fields)


def _tick_state(**arrays) -> _TickState:
    """A `_TickState` of the arrays named by `_TICK_FIELDS` (each exactly once)."""
    if set(arrays) != set(_TICK_FIELDS):
        missing, extra = set(_TICK_FIELDS) - set(arrays), set(arrays) - set(_TICK_FIELDS)
        raise TypeError(f"tick state fields: missing {sorted(missing)}, unknown {sorted(extra)}")
    return _make_tick_state(*(arrays[name] for name in _TICK_FIELDS))


@njit(cache=True)
def _set_targets(ws, q_d, dq_d, palm_position, palm_rotation, palm_velocity):
    ws.q_d = q_d
    ws.dq_d = dq_d
    ws.palm_position = palm_position
    ws.palm_rotation = palm_rotation
    ws.palm_velocity = palm_velocity


# params entries
_P_DT, _P_OBSERVER_GAIN, _P_ALPHA_TAU, _P_ALPHA_PARAM, _P_MAX_STEP, _P_HARD_SWITCH, _P_JOINT_WRENCH = range(7)
# tick actions
_BLEND, _RESUME, _DAMP = 0, 1, 2
# tick result bits
_BAD, _STATE_BAD = 1, 2


@njit(cache=True)
def _finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def _all_finite(q, dq, quat):
    return _finite(q) and _finite(dq) and _finite(quat)


@njit(cache=True)
def _kinematics(ws, q, dq, quat, gyro):
    """Step 1 of the tick: rigid-body terms, palm poses, Jacobians and palm terms. gyro (the
    pelvis's angular velocity) enters the momentum observer's terms only; a non-finite
    reading counts as a pelvis at rest."""
    gravity_in_pelvis(quat, ws.gravity_vector)
    if _finite(gyro):
        ws.root_w[:] = gyro
    else:
        ws.root_w[:] = 0.0
    rigid_body_terms(
        ws.parent,
        ws.joint_rotation,
        ws.joint_translation,
        ws.axis,
        ws.mass,
        ws.lever,
        ws.inertia,
        ws.armature,
        q,
        dq,
        ws.gravity_vector,
        ws.root_w,
        ws.rb_rotation,
        ws.rb_origin,
        ws.rb_axis,
        ws.rb_velocity,
        ws.rb_momentum,
        ws.rb_mass_moment,
        ws.rb_subtree_mass,
        ws.gravity,
        ws.momentum_gen,
        ws.coriolis_t_dq,
    )
    for h in range(2):
        frame_pose_jacobian(
            ws.frame_joint[h],
            ws.frame_rotation[h],
            ws.frame_translation[h],
            ws.arm_index[h],
            ws.support[h],
            ws.rb_rotation,
            ws.rb_origin,
            ws.rb_axis,
            ws.position[h],
            ws.rotation[h],
            ws.jacobian[h],
        )
        if ws.params[_P_JOINT_WRENCH] != 0.0:  # the palm's waist columns, for the joint wrench solve
            frame_jacobian_columns(
                ws.position[h], WAIST_COLUMNS, ws.waist_support[h], ws.rb_origin, ws.rb_axis, ws.waist_jacobian[h]
            )
        c0 = ws.arm_start[h]
        hand_terms_one(
            ws.jacobian[h],
            dq[c0 : c0 + 7],
            ws.position[h],
            ws.rotation[h],
            ws.palm_position[h],
            ws.palm_rotation[h],
            ws.lam_est,
            ws.lam_ns,
            ws.twist[h],
            ws.jt_pinv[h],
            ws.nullspace[h],
            ws.error[h],
            ws.hand_work,
        )


@njit(cache=True)
def _tick(ws, q, dq, tau_measured, quat, gyro, acc, action):
    """The whole tick (steps 1-5) in one compiled call. action: _BLEND, _RESUME (blend,
    the filter restarting from the last sent torque) or _DAMP (the damping fallback's
    gravity torque). Writes ws.tau_out and ws.flags; returns _BAD when a non-finite torque
    was caught, plus _STATE_BAD when the reading itself is not finite (then the last torque
    is repeated and nothing else changes)."""
    params = ws.params
    max_step = params[_P_MAX_STEP]
    if not _all_finite(q, dq, quat):
        _safety(ws.last_tau, ws.last_tau, ws.limits, max_step, ws.tau_out, ws.flags[0], ws.flags[1])
        return _BAD | _STATE_BAD
    n = q.shape[0]
    dt = params[_P_DT]
    # 1. robot model, palm terms, momentum observer, palm wrenches
    _kinematics(ws, q, dq, quat, gyro)
    # The observer sees the pelvis move: its rotation (the gyro) in the momentum terms and
    # its acceleration in the apparent gravity (from the accelerometer), so a base that
    # steps or sways reads as no contact. The experts compensate the IMU orientation's
    # gravity (a noisy accelerometer has no place in a feed-forward torque). A non-finite
    # accelerometer reading falls back to the latter.
    if not ws.primed[0]:
        ws.last_w[:] = ws.root_w  # no angular acceleration from before a reset
    if _finite(acc):
        apparent_gravity_into(acc, ws.root_w, ws.last_w, ws.imu_offset, dt, ws.apparent_gravity)
        gravity_torque(
            ws.rb_origin, ws.rb_axis, ws.rb_mass_moment, ws.rb_subtree_mass, ws.apparent_gravity, ws.observer_gravity
        )
    else:
        ws.observer_gravity[:] = ws.gravity
    for i in range(n):
        ws.beta[i] = ws.observer_gravity[i] - ws.coriolis_t_dq[i]
    ws.last_w[:] = ws.root_w
    observer_step(
        ws.momentum_gen,
        ws.beta,
        tau_measured,
        ws.p0,
        ws.primed,
        ws.obs_integral,
        ws.residual,
        params[_P_OBSERVER_GAIN],
        dt,
    )
    limit_weights_into(q, ws.joint_lower, ws.joint_upper, LIMIT_BAND, ws.row_weight)
    if params[_P_JOINT_WRENCH] != 0.0:
        joint_palm_wrenches_into(
            ws.residual,
            ws.jacobian,
            ws.waist_jacobian,
            ws.arm_start,
            ws.row_weight,
            ws.wrench_prior,
            ws.wrench_work,
            ws.palm_wrench,
        )
    else:
        palm_wrenches_into(ws.residual, ws.jt_pinv, ws.arm_start, ws.palm_wrench)
    if action == _DAMP:
        bad = _safety(ws.gravity, ws.last_tau, ws.limits, max_step, ws.tau_out, ws.flags[0], ws.flags[1])
        ws.filtered_tau[:] = ws.tau_out
        ws.hy_integral[:] = 0.0
        return _BAD if bad else 0
    if action == _RESUME:
        ws.filtered_tau[:] = ws.last_tau  # resume from what is being applied
    # profile values and weights: first-order filter towards their targets
    alpha = params[_P_ALPHA_PARAM]
    gains, target = ws.gains, ws.gains_target
    for i in range(gains.shape[0]):
        gains[i] += alpha * (target[i] - gains[i])
    w, wt = ws.weights_used, ws.weights_target
    for e in range(4):
        ws.weights[e] += alpha * (wt[e] - ws.weights[e])
    if params[_P_HARD_SWITCH] != 0.0:
        best = 0
        for e in range(1, 4):
            if wt[e] > wt[best]:
                best = e
        for e in range(4):
            w[e] = 1.0 if e == best else 0.0
    else:
        w[:] = ws.weights
    # 2. experts
    for h in range(2):
        for k in range(3):
            ws.palm_force[h, k] = -ws.palm_wrench[h, k]
    et = ws.expert_torques
    kp, kd = ws.pos_gains
    position_torque(et[0], q, dq, ws.q_d, ws.dq_d, kp, kd)
    ji_k, ji_d = ws.ji_gains
    joint_impedance_torque(et[1], q, dq, ws.q_d, ws.dq_d, ws.gravity, ji_k, ji_d)
    ca_k, ca_d, ca_nk, ca_nd, ca_jd, ca_wk, ca_wd = ws.ca_gains
    cartesian_impedance_torque(
        et[2],
        q,
        dq,
        ws.q_d,
        ws.palm_velocity,
        ws.gravity,
        ws.jacobian,
        ws.twist,
        ws.nullspace,
        ws.error,
        ws.arm_start,
        ca_k,
        ca_d,
        ca_nk,
        ca_nd,
        ca_jd,
        ca_wk,
        ca_wd,
        ws.work,
    )
    hy_frame, hy_sel, hy_force, hy_k, hy_d, hy_scalars, hy_wk, hy_wd, hy_nk, hy_nd, hy_jd = ws.hy_gains
    hybrid_torque(
        et[3],
        q,
        dq,
        ws.q_d,
        ws.palm_velocity,
        ws.gravity,
        ws.jacobian,
        ws.twist,
        ws.nullspace,
        ws.error,
        ws.arm_start,
        ws.palm_force,
        hy_frame,
        hy_sel,
        hy_force,
        hy_k,
        hy_d,
        hy_scalars,
        hy_wk,
        hy_wd,
        hy_nk,
        hy_nd,
        hy_jd,
        ws.hy_integral,
        dt,
        w[3] > 1e-3,
        ws.work,
    )
    # 3. blend, 4. low-pass
    last_tau, filtered = ws.last_tau, ws.filtered_tau
    alpha_tau = params[_P_ALPHA_TAU]
    bad = False
    for i in range(n):
        b = 0.0
        for e in range(4):
            if w[e] != 0.0:  # an unused expert's non-finite torque must not poison the blend
                b += w[e] * et[e, i]
        if not np.isfinite(b):
            b = last_tau[i]
            bad = True
        filtered[i] += alpha_tau * (b - filtered[i])
    for i in range(n):
        if not np.isfinite(filtered[i]):
            filtered[i] = last_tau[i]
            bad = True
    # 5. safety
    if _safety(filtered, last_tau, ws.limits, max_step, ws.tau_out, ws.flags[0], ws.flags[1]):
        bad = True
    return _BAD if bad else 0


@njit(cache=True)
def _safety(tau_in, last_tau, limits, max_step, tau, saturated, rate_limited):
    """`apply_safety` into given arrays (tau_in may be last_tau); returns bad."""
    bad = False
    for i in range(tau_in.shape[0]):
        x = tau_in[i]
        if not np.isfinite(x):
            x = last_tau[i]
            bad = True
        saturated[i] = False
        rate_limited[i] = False
        if abs(x) > limits[i]:
            saturated[i] = True
            x = limits[i] if x > 0 else -limits[i]
        d = x - last_tau[i]
        if abs(d) > max_step:
            rate_limited[i] = True
            d = max_step if d > 0 else -max_step
        tau[i] = last_tau[i] + d
        last_tau[i] = tau[i]
    return bad


def damping_gains(kd: float, tau_ff: np.ndarray, dq: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Per-joint damping gains [N m s/rad] for the fallback's law tau = tau_ff - kd_j dq_j:
    `kd` wherever that stays within +/- limits [N m], else the largest gain that does,
    kd_j = (limit_j + sign(dq_j) tau_ff_j) / |dq_j| (tau_ff within its limits, so kd_j >= 0):
    a fast joint is braked at its torque limit, as its driver would saturate it, and the
    command never asks for more."""
    speed = np.abs(dq)
    room = limits + np.sign(dq) * tau_ff  # [N m] braking torque left before the limit
    with np.errstate(divide="ignore", invalid="ignore"):
        cap = np.where(speed > 0.0, np.maximum(room, 0.0) / speed, np.inf)
    return np.minimum(float(kd), cap)


@njit(cache=True)
def apply_safety(tau_in, last_tau, limits, max_step):
    """Safety, in order: non-finite guard (keep the last sent torque), per-motor clamp to
    +/- limits [N m], rate limit of +/- max_step [N m] per tick relative to the last sent
    torque. Updates last_tau in place; returns (torque, saturated, rate_limited, bad)."""
    n = tau_in.shape[0]
    tau = np.empty(n)
    saturated = np.zeros(n, dtype=np.bool_)
    rate_limited = np.zeros(n, dtype=np.bool_)
    bad = _safety(tau_in, last_tau, limits, max_step, tau, saturated, rate_limited)
    return tau, saturated, rate_limited, bad


class MetaController:
    """Blends the four experts into one safe `MotorCommand` per tick.

    model: the robot-side model (built from the same description as the robot); the tick
    evaluates its `kinematic_tree()` in compiled code and leaves `model` itself untouched.
    config: `MetaControllerConfig`.
    """

    def __init__(
        self, model: RobotModel, config: MetaControllerConfig = MetaControllerConfig(), *, control_dt: float = 0.002
    ) -> None:
        if tuple(model.joints) != UPPER_BODY_JOINTS:
            raise ConfigError("MetaController needs a RobotModel of the upper-body joints in UPPER_BODY_JOINTS order")
        self.model = model
        self.config = config
        self.dt = float(control_dt)
        self.hands = HandKinematics()
        self.observer = MomentumObserver(_N, gain=config.observer_gain)
        self.hybrid_state = HybridForceState()
        self._limits = torque_limits(UPPER_BODY_JOINTS)
        self._max_step = config.torque_rate_limit * self.dt
        self._alpha_tau = 1.0 - np.exp(-2 * np.pi * config.torque_cutoff_hz * self.dt)
        tc = config.parameter_time_constant
        self._alpha_param = 1.0 if tc == 0 else 1.0 - np.exp(-self.dt / tc)
        self._gains = _FlatGains(ExpertProfiles().gains())
        self.palm_wrench = np.zeros((2, 6))
        self.expert_torques = np.zeros((len(EXPERTS), _N))
        self._weights_target = np.zeros(len(EXPERTS))
        self._weights = np.zeros(len(EXPERTS))
        self._last_tau = np.zeros(_N)
        self._filtered_tau = np.zeros(_N)
        self._tau_out = np.zeros(_N)
        self._flags = np.zeros((2, _N), dtype=np.bool_)
        self._weights_used = np.zeros(len(EXPERTS))
        self._waist_jacobian = np.zeros((2, 6, 3))  # each palm's waist columns (joint solve)
        self._row_weight = np.ones(_N)  # each joint's weight in the joint solve (its limits)
        self._ws = self._bind()
        self.reset()

    def _bind(self) -> _TickState:
        tree = self.model.kinematic_tree(PALM_SITES)
        rb = RigidBodyTerms(tree)
        lower, upper = self.model.position_limits()
        h, obs = self.hands, self.observer
        v = self._gains.views
        pos, ji, ca, hy = v["position"], v["joint_impedance"], v["cartesian_impedance"], v["hybrid"]
        placeholder = ControlTargets(np.zeros(_N))
        params = np.zeros(7)
        params[[_P_DT, _P_OBSERVER_GAIN, _P_ALPHA_TAU, _P_ALPHA_PARAM, _P_MAX_STEP]] = (
            self.dt,
            obs.gain,
            self._alpha_tau,
            self._alpha_param,
            self._max_step,
        )
        params[_P_HARD_SWITCH] = 1.0 if self.config.hard_switch else 0.0
        params[_P_JOINT_WRENCH] = 1.0 if self.config.palm_wrench_solve == "joint" else 0.0
        self._params = params
        return _tick_state(
            parent=tree.parent,
            joint_rotation=tree.joint_rotation,
            joint_translation=tree.joint_translation,
            axis=tree.axis,
            mass=tree.mass,
            lever=tree.lever,
            inertia=tree.inertia,
            armature=tree.armature,
            frame_joint=tree.frame_joint,
            frame_rotation=tree.frame_rotation,
            frame_translation=tree.frame_translation,
            arm_index=ARM_INDEX,
            support=frame_support(tree, ARM_INDEX),
            rb_rotation=rb.rotation,
            rb_origin=rb.origin,
            rb_axis=rb.world_axis,
            rb_velocity=rb.velocity,
            rb_momentum=rb.momentum,
            rb_mass_moment=rb.mass_moment,
            rb_subtree_mass=rb.subtree_mass,
            gravity=rb.gravity,
            momentum_gen=rb.momentum_gen,
            coriolis_t_dq=rb.coriolis_t_dq,
            gravity_vector=rb.gravity_vector,
            apparent_gravity=np.zeros(3),
            root_w=np.zeros(3),
            last_w=np.zeros(3),
            imu_offset=np.array(IMU_IN_PELVIS),
            observer_gravity=np.zeros(_N),
            position=h.position,
            rotation=h.rotation,
            jacobian=h.jacobian,
            twist=h.twist,
            jt_pinv=h.jt_pinv,
            nullspace=h.nullspace,
            error=h.error,
            lam_est=LAMBDA2_ESTIMATOR.copy(),
            lam_ns=LAMBDA2_NULLSPACE.copy(),
            residual=obs.residual,
            obs_integral=obs._integral,
            p0=obs._p0,
            primed=obs._primed,
            palm_wrench=self.palm_wrench,
            palm_force=np.zeros((2, 3)),
            beta=np.zeros(_N),
            waist_jacobian=self._waist_jacobian,
            waist_support=frame_support(tree, WAIST_COLUMNS),
            wrench_prior=joint_prior(),
            wrench_work=np.zeros(JOINT_WORK),
            joint_lower=lower,
            joint_upper=upper,
            row_weight=self._row_weight,
            q_d=placeholder.q_d,
            dq_d=placeholder.dq_d,
            palm_position=placeholder.palm_position,
            palm_rotation=placeholder.palm_rotation,
            palm_velocity=placeholder.palm_velocity,
            gains=self._gains.values,
            gains_target=self._gains.target,
            pos_gains=(pos["kp"], pos["kd"]),
            ji_gains=(ji["stiffness"], ji["damping"]),
            ca_gains=(
                ca["stiffness"],
                ca["damping"],
                ca["nullspace_stiffness"],
                ca["nullspace_damping"],
                ca["joint_damping"],
                ca["waist_stiffness"],
                ca["waist_damping"],
            ),
            hy_gains=(
                hy["task_frame"],
                hy["force_selection"],
                hy["force"],
                hy["stiffness"],
                hy["damping"],
                hy["scalars"],
                hy["waist_stiffness"],
                hy["waist_damping"],
                hy["nullspace_stiffness"],
                hy["nullspace_damping"],
                hy["joint_damping"],
            ),
            weights=self._weights,
            weights_target=self._weights_target,
            weights_used=self._weights_used,
            expert_torques=self.expert_torques,
            filtered_tau=self._filtered_tau,
            last_tau=self._last_tau,
            limits=self._limits,
            hy_integral=self.hybrid_state.integral,
            arm_start=ARM_START,
            params=params,
            tau_out=self._tau_out,
            flags=self._flags,
            work=np.zeros((7, 7)),
            hand_work=np.zeros(HAND_WORK),
        )

    # -- commands ------------------------------------------------------------------------
    def reset(self) -> None:
        self._started = False
        self._has_command = False
        self._targets: ControlTargets | None = None
        # Until the first command: hold the current posture with a stiff, gravity-compensated
        # joint impedance (the position expert alone would sag under gravity first).
        self._weights_target[:] = [0.0, 1.0, 0.0, 0.0]
        self._weights[:] = self._weights_target
        self._gains.set_target(_HOLD_PROFILES.gains())
        self._gains.values[:] = self._gains.target
        self._last_command_time: float | None = None
        self._estop = False
        self._last_tau[:] = 0.0
        self._filtered_tau[:] = 0.0
        self._time = 0.0
        self._mode: ControllerMode = "hold"
        self.observer.reset()
        self.hybrid_state.reset()
        self.status = ControllerStatus("hold", self._weights.copy(), np.zeros(_N, bool), np.zeros(_N, bool), False)

    def set_command(self, targets: ControlTargets, profiles: ExpertProfiles, weights) -> None:
        """New targets, profiles and weights (validated; the last valid set stays on error).
        Feeds the watchdog. The targets' arrays are used by reference until the next command."""
        if not isinstance(targets, ControlTargets) or not isinstance(profiles, ExpertProfiles):
            raise ConfigError("set_command takes ControlTargets and ExpertProfiles")
        g = check_weights(weights)
        self._gains.set_target(profiles.gains())
        self._weights_target[:] = g
        self._use_targets(targets)
        self._last_command_time = self._time
        self._has_command = True

    def _use_targets(self, targets: ControlTargets) -> None:
        self._targets = targets
        c = np.ascontiguousarray  # the arrays themselves (ControlTargets makes them contiguous floats)
        _set_targets(
            self._ws,
            c(targets.q_d, dtype=float),
            c(targets.dq_d, dtype=float),
            c(targets.palm_position, dtype=float),
            c(targets.palm_rotation, dtype=float),
            c(targets.palm_velocity, dtype=float),
        )

    def set_estimate(self, estimate: PalmEstimate) -> None:
        """Estimate the palm wrenches as `estimate` says (its solve, "joint" or "arm", and
        its observer gain K_o [1/s]) from the next tick on. The observer's residual carries
        over (`MomentumObserver.set_gain`) and neither solve keeps state, so the estimate
        does not jump beyond the difference between the two solves."""
        self.config = self.config.reading(estimate)  # validates
        self._params[_P_JOINT_WRENCH] = 1.0 if estimate.solve == "joint" else 0.0
        self.observer.set_gain(self.config.observer_gain)
        self._params[_P_OBSERVER_GAIN] = self.config.observer_gain

    def palm_wrench_conditioning(self) -> np.ndarray:
        """Per hand (2,), the smallest singular value [-] of the Jacobian its palm wrench was
        solved through at the last tick: the palm's 6 x 7 over its arm (palm_wrench_solve
        "arm") or 6 x 10 over the waist and its arm ("joint", each column scaled by the square
        root of its joint's weight, so a joint on its stop counts as absent). Below
        `force_estimator.WELL_CONDITIONED` a palm force and a palm moment look alike in the
        joint torques and the estimate is not to be trusted."""
        if self.config.palm_wrench_solve == "joint":
            jac = np.concatenate([self._waist_jacobian, self.hands.jacobian], axis=2)
            w = np.sqrt(self._row_weight)
            jac = jac * np.stack([np.r_[w[WAIST_COLUMNS], w[row]] for row in ARM_INDEX])[:, None, :]
        else:
            jac = self.hands.jacobian
        return np.linalg.svd(jac, compute_uv=False)[:, -1]

    def estop(self) -> None:
        """Damping mode until `release()`."""
        self._estop = True

    def release(self) -> None:
        self._estop = False
        self._last_command_time = self._time

    @property
    def weights(self) -> np.ndarray:
        """The weights in use after filtering (one-hot in hard-switch mode)."""
        return self._effective_weights()

    def _effective_weights(self) -> np.ndarray:
        if self.config.hard_switch:
            onehot = np.zeros(len(EXPERTS))
            onehot[int(np.argmax(self._weights_target))] = 1.0
            return onehot
        return self._weights

    # -- the tick --------------------------------------------------------------------------
    def _bumpless_start(self, state: RobotState) -> None:
        _kinematics(self._ws, state.q, state.dq, state.imu_quat, state.imu_gyro)
        self._use_targets(
            ControlTargets(state.q.copy(), np.zeros(_N), self.hands.position.copy(), self.hands.rotation.copy())
        )
        tau0 = np.where(np.isfinite(state.tau), state.tau, 0.0)
        self._last_tau[:] = tau0
        self._filtered_tau[:] = tau0
        self._last_command_time = state.time
        self._started = True

    def step(self, state: RobotState) -> MotorCommand:
        """One control tick: the command to send for this state."""
        self._time = state.time
        action = _BLEND
        if not self._started and _all_finite(state.q, state.dq, state.imu_quat):
            self._bumpless_start(state)
        damping = False
        if self._started:
            assert self._last_command_time is not None  # _bumpless_start set it
            damping = self._estop or self._time - self._last_command_time > self.config.watchdog_timeout
            if damping:
                action = _DAMP
            elif self._mode.startswith("damping"):
                action = _RESUME
        code = _tick(self._ws, state.q, state.dq, state.tau, state.imu_quat, state.imu_gyro, state.imu_acc, action)
        if code & _STATE_BAD:
            # A corrupt reading: nothing can be computed from it. The tick repeated the last
            # torque (through the safety stage); say so. The next good reading resumes.
            self._publish(True)
            return MotorCommand.torque(self._tau_out)
        if damping:
            self._mode = "damping: e-stop" if self._estop else "damping: watchdog"
            self._publish(bool(code & _BAD))
            kd = damping_gains(self.config.damping_kd, self._tau_out, state.dq, self._limits)
            return MotorCommand(state.q.copy(), np.zeros(_N), np.zeros(_N), kd, self._tau_out.copy())
        self._mode = "active" if self._has_command else "hold"
        self._publish(bool(code & _BAD))
        return MotorCommand.torque(self._tau_out)

    def _publish(self, non_finite: bool) -> None:
        flags = self._flags.copy()
        self.status = ControllerStatus(self._mode, self._effective_weights().copy(), flags[0], flags[1], non_finite)
