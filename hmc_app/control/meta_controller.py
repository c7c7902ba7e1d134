"""HMC-Controller: the four experts blended in torque space, filtered, and made safe.

Every tick, from `RobotState` and the robot-side model only:

1. robot model, palm kinematics and the momentum observer are updated;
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

The array work of steps 2-5 is one numba-compiled call (`_blend_tick`); the first call in
a fresh checkout compiles it (some seconds, then cached on disk).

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
its status; the next command resumes from the current state. `estop()` forces the same
damping mode until `release()`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from hmc_app.control.cartesian_impedance import CartesianImpedanceProfile, cartesian_impedance_torque
from hmc_app.control.force_estimator import MomentumObserver, palm_wrenches
from hmc_app.control.hand_kinematics import ARM_START, HandKinematics
from hmc_app.control.hybrid_force_position import HybridForcePositionProfile, HybridForceState, hybrid_torque
from hmc_app.control.joint_impedance import JointImpedanceProfile, joint_impedance_torque
from hmc_app.control.position_controller import STIFF_KD, STIFF_KP, PositionProfile, position_torque
from hmc_app.control.targets import ControlTargets
from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS, torque_limits
from hmc_app.robot.robot_model import RobotModel
from hmc_app.robot.robot_interface import MotorCommand, RobotState

__all__ = ["EXPERTS", "ExpertProfiles", "MetaControllerConfig", "MetaController", "ControllerStatus", "check_weights",
           "apply_safety"]

#: Expert order of the weight vector g.
EXPERTS: tuple[str, ...] = ("position", "joint_impedance", "cartesian_impedance", "hybrid")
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
    hard_switch: use the argmax expert only (baselines, ablation)."""

    torque_cutoff_hz: float = 60.0
    torque_rate_limit: float = 1000.0
    watchdog_timeout: float = 0.5
    damping_kd: float = 8.0
    parameter_time_constant: float = 0.05
    observer_gain: float = 40.0
    hard_switch: bool = False

    def __post_init__(self) -> None:
        for name in ("torque_cutoff_hz", "torque_rate_limit", "watchdog_timeout", "damping_kd", "observer_gain"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ConfigError(f"MetaControllerConfig.{name} must be positive")
        if not np.isfinite(self.parameter_time_constant) or self.parameter_time_constant < 0:
            raise ConfigError("MetaControllerConfig.parameter_time_constant must be >= 0")


@dataclass(frozen=True)
class ControllerStatus:
    """mode: 'hold' (no command yet), 'active', 'damping: watchdog', 'damping: e-stop';
    weights: the filtered weights in use; saturated / rate_limited: per joint this tick;
    non_finite: a non-finite torque was caught this tick."""

    mode: str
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


class MetaController:
    """Blends the four experts into one safe `MotorCommand` per tick.

    model: the robot-side model (built from the same description as the robot);
    config: `MetaControllerConfig`.
    """

    def __init__(self, model: RobotModel, config: MetaControllerConfig = MetaControllerConfig(), *,
                 control_dt: float = 0.002) -> None:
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
        # The filtered gains as the kernel takes them: views into one buffer, bound once.
        v = self._gains.views
        pos, ji, ca, hy = v["position"], v["joint_impedance"], v["cartesian_impedance"], v["hybrid"]
        self._kernel_gains = (
            pos["kp"], pos["kd"], ji["stiffness"], ji["damping"],
            ca["stiffness"], ca["damping"], ca["nullspace_stiffness"], ca["nullspace_damping"], ca["joint_damping"],
            ca["waist_stiffness"], ca["waist_damping"],
            hy["task_frame"], hy["force_selection"], hy["force"], hy["stiffness"], hy["damping"], hy["scalars"],
            hy["waist_stiffness"], hy["waist_damping"], hy["nullspace_stiffness"], hy["nullspace_damping"],
            hy["joint_damping"])
        self.palm_wrench = np.zeros((2, 6))
        self.expert_torques = np.zeros((len(EXPERTS), _N))
        self.reset()

    # -- commands ------------------------------------------------------------------------
    def reset(self) -> None:
        self._started = False
        self._has_command = False
        self._targets: ControlTargets | None = None
        # Until the first command: hold the current posture with a stiff, gravity-compensated
        # joint impedance (the position expert alone would sag under gravity first).
        self._weights_target = np.array([0.0, 1.0, 0.0, 0.0])
        self._weights = self._weights_target.copy()
        self._gains.set_target(_HOLD_PROFILES.gains())
        self._gains.values[:] = self._gains.target
        self._last_command_time: float | None = None
        self._estop = False
        self._last_tau = np.zeros(_N)
        self._filtered_tau = np.zeros(_N)
        self._time = 0.0
        self._mode = "hold"
        self.observer.reset()
        self.hybrid_state.reset()
        self.status = ControllerStatus("hold", self._weights.copy(), np.zeros(_N, bool), np.zeros(_N, bool), False)

    def set_command(self, targets: ControlTargets, profiles: ExpertProfiles, weights) -> None:
        """New targets, profiles and weights (validated; the last valid set stays on error).
        Feeds the watchdog."""
        if not isinstance(targets, ControlTargets) or not isinstance(profiles, ExpertProfiles):
            raise ConfigError("set_command takes ControlTargets and ExpertProfiles")
        g = check_weights(weights)
        self._targets = targets
        self._gains.set_target(profiles.gains())
        self._weights_target = g
        self._last_command_time = self._time
        self._has_command = True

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
        self.hands.update(self.model, state.dq)
        self._targets = ControlTargets(state.q.copy(), np.zeros(_N), self.hands.position.copy(),
                                       self.hands.rotation.copy())
        tau0 = np.where(np.isfinite(state.tau), state.tau, 0.0)
        self._last_tau = tau0.copy()
        self._filtered_tau = tau0.copy()
        self._last_command_time = state.time
        self._started = True

    def step(self, state: RobotState) -> MotorCommand:
        """One control tick: the command to send for this state."""
        q, dq = state.q, state.dq
        self._time = state.time
        if not _all_finite(q, dq, state.imu_quat):
            # A corrupt reading: nothing can be computed from it. Repeat the last torque
            # (through the safety stage) and say so; the next good reading resumes.
            tau, sat, rate, _ = apply_safety(self._last_tau, self._last_tau, self._limits, self._max_step)
            self._publish(sat, rate, True)
            return MotorCommand.torque(tau)
        self.model.update(q, dq, state.imu_quat)
        if not self._started:
            self._bumpless_start(state)
        self.hands.update(self.model, dq, self._targets.palm_position, self._targets.palm_rotation)
        residual = self.observer.update(self.model, dq, state.tau, self.dt)
        self.palm_wrench = palm_wrenches(residual, self.hands)
        tau_g = self.model.gravity_torques()

        stale = self._time - self._last_command_time > self.config.watchdog_timeout
        if self._estop or stale:
            self._mode = "damping: e-stop" if self._estop else "damping: watchdog"
            tau_ff, sat, rate, bad = apply_safety(tau_g, self._last_tau, self._limits, self._max_step)
            self._filtered_tau = tau_ff.copy()
            self.hybrid_state.reset()
            self._publish(sat, rate, bad)
            return MotorCommand(q.copy(), np.zeros(_N), np.zeros(_N), np.full(_N, self.config.damping_kd), tau_ff)
        if self._mode.startswith("damping"):
            self._filtered_tau = self._last_tau.copy()  # resume from what is being applied
        self._mode = "active" if self._has_command else "hold"

        gf = self._gains
        gf.values += self._alpha_param * (gf.target - gf.values)
        self._weights += self._alpha_param * (self._weights_target - self._weights)
        w = self._effective_weights()
        t, h = self._targets, self.hands
        tau, saturated, rate_limited, bad = _blend_tick(
            q, dq, t.q_d, t.dq_d, t.palm_velocity, tau_g, h.jacobian, h.twist, h.nullspace, h.error, ARM_START,
            -self.palm_wrench[:, :3], *self._kernel_gains, self.hybrid_state.integral, self.dt, w[3] > 1e-3,
            w, self.expert_torques, self._filtered_tau, self._last_tau, self._alpha_tau, self._limits, self._max_step)
        self._publish(saturated, rate_limited, bad)
        return MotorCommand.torque(tau)

    def _publish(self, saturated, rate_limited, non_finite: bool) -> None:
        self.status = ControllerStatus(self._mode, self._effective_weights().copy(), saturated, rate_limited, non_finite)


@njit(cache=True)
def _blend_tick(q, dq, q_d, dq_d, palm_velocity, tau_g, jacobian, twist, nullspace, error, arm_start, palm_force,
                kp, kd, ji_stiffness, ji_damping,
                ca_stiffness, ca_damping, ca_ns_stiffness, ca_ns_damping, ca_joint_damping, ca_waist_stiffness,
                ca_waist_damping,
                hy_frame, hy_selection, hy_force, hy_stiffness, hy_damping, hy_scalars, hy_waist_stiffness,
                hy_waist_damping, hy_ns_stiffness, hy_ns_damping, hy_joint_damping, hy_integral, dt, hy_active,
                weights, expert_torques, filtered_tau, last_tau, alpha_tau, limits, max_step):
    """Steps 2-5 of the tick (experts, blend, low-pass, safety) in one compiled call.
    Updates expert_torques, filtered_tau, last_tau and hy_integral in place; returns the
    torque to send, the saturated and rate-limited masks and whether a non-finite value
    was caught."""
    expert_torques[0] = position_torque(q, dq, q_d, dq_d, kp, kd)
    expert_torques[1] = joint_impedance_torque(q, dq, q_d, dq_d, tau_g, ji_stiffness, ji_damping)
    expert_torques[2] = cartesian_impedance_torque(q, dq, q_d, palm_velocity, tau_g, jacobian, twist, nullspace, error,
                                                   arm_start, ca_stiffness, ca_damping, ca_ns_stiffness, ca_ns_damping,
                                                   ca_joint_damping, ca_waist_stiffness, ca_waist_damping)
    expert_torques[3] = hybrid_torque(q, dq, q_d, palm_velocity, tau_g, jacobian, twist, nullspace, error, arm_start,
                                      palm_force, hy_frame, hy_selection, hy_force, hy_stiffness, hy_damping, hy_scalars,
                                      hy_waist_stiffness, hy_waist_damping, hy_ns_stiffness, hy_ns_damping,
                                      hy_joint_damping, hy_integral, dt, hy_active)
    n = q.shape[0]
    bad = False
    for i in range(n):
        b = 0.0
        for e in range(4):
            if weights[e] != 0.0:  # an unused expert's non-finite torque must not poison the blend
                b += weights[e] * expert_torques[e, i]
        if not np.isfinite(b):
            b = last_tau[i]
            bad = True
        filtered_tau[i] += alpha_tau * (b - filtered_tau[i])
    for i in range(n):
        if not np.isfinite(filtered_tau[i]):
            filtered_tau[i] = last_tau[i]
            bad = True
    tau, saturated, rate_limited, bad_out = apply_safety(filtered_tau, last_tau, limits, max_step)
    bad = bad or bad_out
    return tau, saturated, rate_limited, bad


@njit(cache=True)
def apply_safety(tau_in, last_tau, limits, max_step):
    """Safety, in order: non-finite guard (keep the last sent torque), per-motor clamp to
    +/- limits [N m], rate limit of +/- max_step [N m] per tick relative to the last sent
    torque. Updates last_tau in place; returns (torque, saturated, rate_limited, bad)."""
    n = tau_in.shape[0]
    tau = np.empty(n)
    saturated = np.zeros(n, dtype=np.bool_)
    rate_limited = np.zeros(n, dtype=np.bool_)
    bad = False
    for i in range(n):
        x = tau_in[i]
        if not np.isfinite(x):
            x = last_tau[i]
            bad = True
        if abs(x) > limits[i]:
            saturated[i] = True
            x = limits[i] if x > 0 else -limits[i]
        d = x - last_tau[i]
        if abs(d) > max_step:
            rate_limited[i] = True
            d = max_step if d > 0 else -max_step
        tau[i] = last_tau[i] + d
        last_tau[i] = tau[i]
    return tau, saturated, rate_limited, bad


@njit(cache=True)
def _all_finite(q, dq, quat):
    for x in (q, dq, quat):
        for i in range(x.shape[0]):
            if not np.isfinite(x[i]):
                return False
    return True
