"""Scripted experts: a skilled teleoperator's script, replayed through the same session.

A `ScriptedExpert` drives a `ControlSession` exactly as the teleop page does: it streams an
`OperatorCommand` at 50 Hz (every `COMMAND_EVERY` = 10 control ticks) with palm pose targets
(pelvis frame), joint targets q_d from the arm/waist IK (`hmc_app.robot.ik.ArmWaistIK`;
with the position expert in the blend, corrected for its gravity sag as the page corrects
them, `position_controller.sag_precompensated`),
expert profiles, blend weights, the whole-body command and the modality id. Its episodes
therefore go through the same meta-controller and recorder as teleoperation.

Perception: the script reads privileged object state from the simulator (table height,
bottle position, cabinet pose) and corrupts it once per episode with Gaussian noise of
standard deviation `PERCEPTION_NOISE` = 1.5 cm per axis, clipped to +/-3 cm (yaw angles get
`YAW_NOISE` = 1.5 deg), drawn from `numpy.random.default_rng([seed, NOISE_STREAM])`: the
same episode seed gives the same noise for both kinds of expert (a paired comparison), and
the noise stream is independent of the task's own randomizer.

Three kinds (`KINDS`):

* ``position``: the position expert throughout (weights [1, 0, 0, 0], modality 0, stiff
  default `PositionProfile`), joint targets from IK toward the noisy waypoints. Contact is
  made the only way a position interface can: by commanding the palm a little into the
  surface. This is the cheap, abundant kind of data.
* ``multi``: switches experts by phase as a skilled operator would: the position expert in
  free space, then at contact the expert the contact needs. Each task's phase table
  (`ScriptedExpert.PHASES`, rows of `Phase`) says which expert runs which phase; the
  weights ramp linearly over `Segment.blend` seconds (default 0.4 s) from the previous
  expert to the next, and the modality id names the expert in charge from the start of the
  ramp. `phase_experts` hands single phases to another expert (the phase-by-expert
  matrix, `hmc_app.demos.phase_matrix`).
* ``compliant``: the Cartesian-impedance expert throughout (weights [0, 0, 1, 0], modality
  2) with one fixed profile for the whole episode, `COMPLIANT_PROFILE`:
  `COMPLIANT_STIFFNESS` = 400 N/m on every translational axis, `COMPLIANT_ROT_STIFFNESS` =
  10 N m/rad, damping near-critical (D = 2 sqrt(K m), m = 1 kg / 0.01 kg m^2). This is the
  data of the paper's "compliant policy" baseline ("impedance data only"): a teleoperator
  who has a single soft setting, the one the multi scripts use for free-space approaches,
  soft enough that a 3 cm perception error costs 12 N rather than a crash, stiff enough to
  track the waypoints in free space. Contact is made the only way such an operator can: by
  commanding the palm a depth d into the surface so that the spring gives the intended
  force, F = K d (`compliant_depth(F)` = F / `COMPLIANT_STIFFNESS`); each task's script says
  which force (wipe: the hybrid set-point; bottle: the squeeze per palm; drawer: the pull
  that breaks the latch). Every segment's own expert and profiles are ignored.

A script is a list of `Segment`s (steps), each in a phase: each moves the palm targets
from where the previous one ended to its own end pose with a minimum-jerk profile over its
duration. Phases end on sensed events, not clocks (`hmc_app.demos.triggers`: the palm
arrived, the estimated contact force reached, the palm moved so far): a step with a
trigger `until` ends its whole phase when the trigger has held for its debounce time,
whichever of the phase's steps it fires in; the phase's last step waits for it up to its
`timeout`, the safety net. Every phase change is kept (`ScriptedExpert.transitions`:
time, phase, expert, cause) and recorded as a ``phase`` event. In free-space
segments (`correct=True`) the operator closes the loop visually: a correction offset
integrates the palm's tracking error (measured by the robot's own kinematics) with a time
constant of `CORRECTION_TIMECONST` = 0.4 s, bounded to 4 cm, and is added to the commanded
targets; in contact segments the correction is frozen, as an operator pressing on a surface
does not chase the hand's deflection.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from hmc_app.control import (
    EXPERTS,
    CartesianImpedanceProfile,
    ControlTargets,
    ExpertProfiles,
    JointImpedanceProfile,
    PositionProfile,
)
from hmc_app.control.position_controller import sag_precompensated
from hmc_app.demos.triggers import LOADED_FORCE, Sensed, Trigger
from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import COMPLIANT_CARTESIAN_ROT_STIFFNESS, COMPLIANT_CARTESIAN_STIFFNESS
from hmc_app.robot.ik import ArmWaistIK
from hmc_app.robot.robot_model import RobotModel
from hmc_app.session import ControlSession, OperatorCommand
from hmc_app.sim.whole_body import WholeBodyCommand, waist_joint_targets
from hmc_app.vocabulary import EXPERT_KINDS

__all__ = [
    "KINDS",
    "Segment",
    "Phase",
    "PhaseChange",
    "DEFAULT_TIMEOUT_MARGIN",
    "ScriptedExpert",
    "PERCEPTION_NOISE",
    "PERCEPTION_NOISE_CLIP",
    "YAW_NOISE",
    "NOISE_STREAM",
    "COMMAND_EVERY",
    "CORRECTION_TIMECONST",
    "COMPLIANT_STIFFNESS",
    "COMPLIANT_ROT_STIFFNESS",
    "COMPLIANT_PROFILE",
    "compliant_depth",
    "min_jerk",
    "pelvis_pose",
]

KINDS = EXPERT_KINDS
#: Perception noise: standard deviation [m] per axis, and its clip [m].
PERCEPTION_NOISE = 0.015
PERCEPTION_NOISE_CLIP = 0.03
#: Standard deviation of yaw estimates [rad].
YAW_NOISE = np.radians(1.5)
#: Second entry of the noise generator's seed sequence (keeps it apart from the task's rng).
NOISE_STREAM = 0x5C12
#: A triggered step's default timeout: its planned duration plus this [s].
DEFAULT_TIMEOUT_MARGIN = 2.0
#: Control ticks between operator commands (50 Hz at the 500 Hz loop).
COMMAND_EVERY = 10
#: Time constant [s] of the operator's visual correction in free space, and its bound [m].
CORRECTION_TIMECONST = 0.4
CORRECTION_LIMIT = 0.04
#: The compliant kind's one Cartesian stiffness: translational [N/m] (all axes, both hands)
#: and rotational [N m/rad].
COMPLIANT_STIFFNESS = COMPLIANT_CARTESIAN_STIFFNESS
COMPLIANT_ROT_STIFFNESS = COMPLIANT_CARTESIAN_ROT_STIFFNESS
#: The compliant kind's profiles, the same for every segment of every episode.
COMPLIANT_PROFILE = ExpertProfiles(
    cartesian_impedance=CartesianImpedanceProfile.uniform(COMPLIANT_STIFFNESS, COMPLIANT_ROT_STIFFNESS)
)


def compliant_depth(force: float) -> float:
    """Depth d [m] the compliant kind commands the palm into a surface to push `force` [N]
    on it at steady state: the spring law F = K d with K = `COMPLIANT_STIFFNESS`."""
    if not np.isfinite(force) or force < 0:
        raise ConfigError(f"compliant_depth: force must be a non-negative number of newtons, got {force!r}")
    return float(force) / COMPLIANT_STIFFNESS


def min_jerk(s: float) -> float:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] (clipped)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def pelvis_pose(session: ControlSession) -> tuple[np.ndarray, np.ndarray]:
    """The pelvis position [m] and rotation in the world (simulator ground truth: the
    script's privileged view, used to put perceived objects into the pelvis frame)."""
    sim = session.sim
    b = sim.model.body("pelvis").id
    return sim.data.xpos[b].copy(), sim.data.xmat[b].reshape(3, 3).copy()


@dataclass(frozen=True)
class Segment:
    """One step of a script.

    name: step name; phase: the phase it belongs to (a row of the task's `PHASES` table;
    default: `name`); duration [s]: time of the planned minimum-jerk motion; palm_position
    (2, 3) and palm_rotation (2, 3, 3): palm targets (pelvis frame) reached at the motion's
    end; expert: the expert in charge (an `EXPERTS` name); profiles: the full
    `ExpertProfiles` in force; blend: weight ramp time [s] from the previous expert;
    whole_body: the lower-body command (None: keep the previous one); correct: apply the
    operator's visual correction (True: all axes; a (x, y, z) mask of pelvis axes: only
    those, e.g. the height of a lifted object); until: the sensed event (`triggers.Trigger`)
    that ends the step (None: the step ends when its motion does); timeout [s]: the safety
    net, the time after which a step with a trigger ends anyway (default: duration + 2 s);
    give_up: when that timeout ends the step with its trigger unmet, the operator gives up:
    the script finishes there, holding the step's targets, instead of going on to the next
    step (a drawer that did not come out is not walked away from).
    """

    name: str
    duration: float
    palm_position: np.ndarray
    palm_rotation: np.ndarray
    expert: str = "position"
    profiles: ExpertProfiles = field(default_factory=ExpertProfiles)
    blend: float = 0.4
    whole_body: WholeBodyCommand | None = None
    correct: bool | tuple[bool, bool, bool] = True
    until: Trigger | None = None
    timeout: float | None = None
    give_up: bool = False
    phase: str = ""

    def __post_init__(self) -> None:
        if self.expert not in EXPERTS:
            raise ConfigError(f"Segment.expert must be one of {', '.join(EXPERTS)}; got {self.expert!r}")
        if not self.duration > 0:
            raise ConfigError("Segment.duration must be positive")
        if self.timeout is not None and not self.timeout >= self.duration:
            raise ConfigError("Segment.timeout must be at least its duration")
        object.__setattr__(self, "palm_position", np.array(self.palm_position, dtype=float).reshape(2, 3))
        object.__setattr__(self, "palm_rotation", np.array(self.palm_rotation, dtype=float).reshape(2, 3, 3))
        if not self.phase:
            object.__setattr__(self, "phase", self.name)

    @property
    def deadline(self) -> float:
        """Seconds after which the step ends whatever it senses."""
        if self.until is None:
            return self.duration
        return self.timeout if self.timeout is not None else self.duration + DEFAULT_TIMEOUT_MARGIN


@dataclass(frozen=True)
class Phase:
    """A row of a task's phase table: the phase's name, the expert the multi-expert script
    gives it (`EXPERTS`), and what the phase is for (one line)."""

    name: str
    expert: str
    purpose: str

    def __post_init__(self) -> None:
        if self.expert not in EXPERTS:
            raise ConfigError(f"Phase.expert must be one of {', '.join(EXPERTS)}; got {self.expert!r}")


@dataclass(frozen=True)
class PhaseChange:
    """The script entered `phase` at `time` [s of simulated time], run by `expert`, because
    of `cause` (``"start"``, the previous phase's trigger, ``"motion done"`` or ``"timeout"``)."""

    time: float
    phase: str
    expert: str
    cause: str


def _one_hot(expert: str) -> np.ndarray:
    w = np.zeros(len(EXPERTS))
    w[EXPERTS.index(expert)] = 1.0
    return w


class ScriptedExpert(ABC):
    """Base of the per-task scripts. Subclasses set `task_name` and `PHASES` (the phase
    table: which expert the multi-expert script gives each phase) and implement `perceive`
    (the noisy privileged estimate) and `script` (the segments, built with `expert_of`).

    kind: ``"position"``, ``"multi"`` or ``"compliant"``; seed: the episode seed (noise
    stream); noise_scale: multiplies the perception noise (0: exact state, for debugging);
    phase_experts: for the multi kind, phases run by another expert than the table's
    (phase name -> `EXPERTS` name; the phase-by-expert matrix). A phase given an expert
    the table does not give it runs that expert's stock profile: the stiff default
    `PositionProfile`, the one soft `COMPLIANT_PROFILE`, the default joint impedance, or
    the hybrid profile the phase defines (its force set-point) where it has one, else the
    default one (zero force along pelvis z, stiffness on x and y).
    """

    task_name: ClassVar[str]
    PHASES: ClassVar[tuple[Phase, ...]]

    def __init__(
        self,
        kind: str,
        *,
        seed: int = 0,
        noise_scale: float = 1.0,
        phase_experts: Mapping[str, str] | None = None,
    ) -> None:
        if kind not in KINDS:
            raise ConfigError(f"unknown expert kind {kind!r}; valid: {', '.join(KINDS)}")
        if not np.isfinite(noise_scale) or noise_scale < 0:
            raise ConfigError("noise_scale must be a non-negative number")
        overrides = dict(phase_experts or {})
        names = [p.name for p in self.PHASES]
        for phase, expert in overrides.items():
            if phase not in names:
                raise ConfigError(f"{self.task_name} has no phase {phase!r}; phases: {', '.join(names)}")
            if expert not in EXPERTS:
                raise ConfigError(f"unknown expert {expert!r} for phase {phase!r}; valid: {', '.join(EXPERTS)}")
        if overrides and kind != "multi":
            raise ConfigError("phase_experts applies to the multi kind only")
        self.kind = kind
        self.phase_experts = overrides
        self.seed = int(seed)
        self.noise_scale = float(noise_scale)
        self.rng = np.random.default_rng([self.seed, NOISE_STREAM])
        self.ik = ArmWaistIK()
        self.segments: list[Segment] = []
        self.phase: str | None = None
        #: Names of the segments entered so far, in order (every one, even one ended early).
        self.phases: list[str] = []
        #: Every phase change of the episode, in order (`PhaseChange`).
        self.transitions: list[PhaseChange] = []
        self.finished = False
        #: Why the operator gave up (the phase and the event it waited for), or None.
        self.gave_up: str | None = None
        self.estimate: dict[str, Any] = {}  # per task: arrays [m] (pelvis frame) and scalars, by name

    # -- the phase table -------------------------------------------------------------------
    @classmethod
    def phase_table(cls) -> dict[str, Phase]:
        """The task's phases by name, in script order."""
        return {p.name: p for p in cls.PHASES}

    def expert_of(self, phase: str) -> str:
        """The expert that runs `phase` in this episode (the kind's one expert, or the
        table's unless `phase_experts` says otherwise)."""
        single = self._single_expert()
        if single is not None:
            return single
        table = self.phase_table()
        if phase not in table:
            raise ConfigError(f"{self.task_name} has no phase {phase!r}")
        return self.phase_experts.get(phase, table[phase].expert)

    def plan(self) -> list[dict[str, str]]:
        """The episode's phase plan, for the recording: per phase (script order) its expert
        and the sensed event that ends it (that of its last step)."""
        rows: dict[str, dict[str, str]] = {}
        for seg in self.segments:
            rows[seg.phase] = {
                "phase": seg.phase,
                "expert": seg.expert,
                "until": seg.until.describe() if seg.until is not None else f"motion done ({seg.duration:.2f} s)",
            }
        return list(rows.values())

    # -- noise ---------------------------------------------------------------------------
    def noise(self, size: int = 3) -> np.ndarray:
        """A position noise draw [m] (per axis N(0, PERCEPTION_NOISE^2), clipped)."""
        n = self.rng.normal(0.0, PERCEPTION_NOISE, size=size) * self.noise_scale
        return np.clip(n, -PERCEPTION_NOISE_CLIP, PERCEPTION_NOISE_CLIP)

    def yaw_noise(self) -> float:
        return float(np.clip(self.rng.normal(0.0, YAW_NOISE), -2 * YAW_NOISE, 2 * YAW_NOISE) * self.noise_scale)

    # -- what a task script provides ----------------------------------------------------------
    @abstractmethod
    def perceive(self, session: ControlSession) -> dict[str, Any]:
        """The noisy estimate of the task's objects, pelvis frame where spatial."""

    @abstractmethod
    def script(self, session: ControlSession, start: ControlTargets) -> list[Segment]:
        """The segments of this episode, from the start palm targets (each segment's
        expert: `expert_of` its phase)."""

    # -- running ---------------------------------------------------------------------------
    def reset(self, session: ControlSession) -> None:
        """Plan the episode from the session's current state."""
        hold = session.hold_command()
        self._gravity_model = RobotModel(session.sim.model)
        self._start = hold.targets
        self._wb = hold.whole_body
        self.ik.reset(hold.targets.q_d)
        self.estimate = self.perceive(session)
        self.segments = self.script(session, hold.targets)
        if not self.segments:
            raise ConfigError(f"{type(self).__name__} produced no segments")
        table = self.phase_table()
        for seg in self.segments:
            if seg.phase not in table:
                raise ConfigError(f"{type(self).__name__}: segment {seg.name!r} is in no phase of PHASES")
        # A step waits for its trigger (up to its timeout) only as its phase's last step;
        # earlier steps of a phase (a search pattern, raster lines) move on when their
        # motion is done, and the trigger ends the whole phase whichever step it fires in.
        self._last_of_phase = [
            k + 1 == len(self.segments) or self.segments[k + 1].phase != seg.phase
            for k, seg in enumerate(self.segments)
        ]
        self._k = -1
        self._t0 = session.sim.time
        self._seg_start = self._t0
        self._phase_start_position = session.controller.hands.position.copy()
        self._loaded_position = np.full((2, 3), np.nan)
        self._held_since: float | None = None
        self._from_pos = hold.targets.palm_position.copy()
        self._from_rot = hold.targets.palm_rotation.copy()
        single = self._single_expert()  # None exactly for the multi kind
        self._weights_from = hold.weights.copy() if single is None else _one_hot(single)
        self._weights_to = self._weights_from.copy()
        self._correction = np.zeros((2, 3))
        self.finished = False
        self.gave_up = None
        self.phases = []
        self.transitions = []
        self._advance(session, "start")

    def _advance(self, session: ControlSession, cause: str, whole_phase: bool = False) -> None:
        """Enter the next step; whole_phase: skip the rest of the current phase first."""
        now = session.sim.time
        previous = None
        if self._k >= 0:
            seg = self.segments[self._k]
            previous = seg.phase
            # The next step starts from where this one's targets are now (a step cut short
            # by its trigger hands over mid-motion, without a jump).
            self._from_pos, self._from_rot = self._targets_at(seg, self._progress(now))
            self._weights_from = self._weights_now(now)
            while whole_phase and not self._last_of_phase[self._k]:
                self._k += 1
        self._k += 1
        if self._k >= len(self.segments):
            self._k = len(self.segments) - 1
            self.finished = True
            return
        seg = self.segments[self._k]
        self._seg_start = now
        self._held_since = None
        self.phase = seg.phase
        self.phases.append(seg.name)
        if seg.phase != previous:
            self._phase_start_position = session.controller.hands.position.copy()
            self._loaded_position = np.full((2, 3), np.nan)
            self.transitions.append(PhaseChange(now, seg.phase, seg.expert, cause))
        self._weights_to = _one_hot(seg.expert)
        if seg.whole_body is not None:
            self._wb = seg.whole_body

    def _progress(self, now: float) -> float:
        seg = self.segments[self._k]
        return min((now - self._seg_start) / seg.duration, 1.0)

    def _single_expert(self) -> str | None:
        """The one expert of a single-expert kind (None for ``multi``)."""
        return {"position": "position", "compliant": "cartesian_impedance"}.get(self.kind)

    def _profiles(self, seg: Segment) -> ExpertProfiles:
        if self.kind == "position":
            return dataclasses.replace(seg.profiles, position=PositionProfile())
        if self.kind == "compliant":
            return COMPLIANT_PROFILE
        if seg.expert == self.phase_table()[seg.phase].expert:
            return seg.profiles
        stock = {
            "position": {"position": PositionProfile()},
            "cartesian_impedance": {"cartesian_impedance": COMPLIANT_PROFILE.cartesian_impedance},
            "joint_impedance": {"joint_impedance": JointImpedanceProfile()},
        }.get(seg.expert, {})
        return dataclasses.replace(seg.profiles, **stock)

    def _weights_now(self, now: float) -> np.ndarray:
        seg = self.segments[self._k]
        single = self._single_expert()
        if single is not None:
            return _one_hot(single)
        s = 1.0 if seg.blend <= 0 else min(max((now - self._seg_start) / seg.blend, 0.0), 1.0)
        w = (1.0 - s) * self._weights_from + s * self._weights_to
        return w / w.sum()

    def _targets_at(self, seg: Segment, s: float) -> tuple[np.ndarray, np.ndarray]:
        a = min_jerk(s)
        pos = self._from_pos + a * (seg.palm_position - self._from_pos)
        rot = np.empty((2, 3, 3))
        for h in range(2):
            rel = pin.log3(seg.palm_rotation[h] @ self._from_rot[h].T)
            rot[h] = pin.exp3(a * rel) @ self._from_rot[h]
        return pos, rot

    def sensed(self, session: ControlSession) -> Sensed:
        """What the robot senses now, for the current step's trigger (`triggers.Sensed`);
        for a trigger that reads it, it also notes where each palm first bears its load in
        the phase (`Sensed.loaded_position`), so call it at every command tick."""
        seg = self.segments[self._k]
        c = session.controller
        force = c.palm_wrench[:, :3].copy()
        d = seg.until.load_direction() if seg.until is not None else None
        if d is not None:  # the palm pushes -F_env along d (the environment's force on it is F_env)
            first = np.isnan(self._loaded_position[:, 0]) & (-force @ d >= LOADED_FORCE)
            self._loaded_position[first] = c.hands.position[first]
        return Sensed(
            palm_position=c.hands.position.copy(),
            palm_force=force,
            start_position=self._phase_start_position,
            target=seg.palm_position,
            motion_done=session.sim.time - self._seg_start >= seg.duration - 1e-9,
            loaded_position=self._loaded_position.copy(),
        )

    def _step_over(self, session: ControlSession) -> tuple[str, bool] | None:
        """Why the current step ends now, and whether that ends its whole phase (a fired
        trigger); None: it goes on."""
        seg = self.segments[self._k]
        now = session.sim.time
        elapsed = now - self._seg_start
        if seg.until is not None:
            if seg.until.condition(self.sensed(session)):
                if self._held_since is None:
                    self._held_since = now
                if now - self._held_since >= seg.until.hold - 1e-9:
                    return seg.until.describe(), True
            else:
                self._held_since = None
            if self._last_of_phase[self._k]:
                return ("timeout", False) if elapsed >= seg.deadline - 1e-9 else None
        return ("motion done", False) if elapsed >= seg.duration - 1e-9 else None

    def act(self, session: ControlSession) -> OperatorCommand:
        """The operator command for now (call every `COMMAND_EVERY` ticks)."""
        now = session.sim.time
        while not self.finished:
            over = self._step_over(session)
            if over is None:
                break
            seg = self.segments[self._k]
            if over[0] == "timeout" and seg.give_up and seg.until is not None:
                self.gave_up = f"{seg.phase}: {seg.until.describe()} not sensed in {seg.deadline:.1f} s"
                self.finished = True
                break
            self._advance(session, *over)
        seg = self.segments[self._k]
        s = 1.0 if self.finished else self._progress(now)
        pos, rot = self._targets_at(seg, s)
        if np.any(seg.correct) and not self.finished:
            measured = session.controller.hands.position
            dt = COMMAND_EVERY * session.sim.control_dt
            mask = np.broadcast_to(np.asarray(seg.correct, dtype=float), (3,))
            self._correction += dt / CORRECTION_TIMECONST * (pos - measured) * mask
            self._correction = np.clip(self._correction, -CORRECTION_LIMIT, CORRECTION_LIMIT)
        cmd_pos = pos + self._correction
        waist = waist_joint_targets(self._wb)
        q_d = self.ik.solve(cmd_pos, rot, waist=waist)
        q_d = q_d.copy()
        q_d[0:3] = waist
        weights = self._weights_now(now)
        profiles = self._profiles(seg)
        last = session.last
        if weights[0] > 1e-4 and last is not None:
            # As the page does: the position expert's gravity sag, corrected in the targets.
            self._gravity_model.update(q_d, np.zeros_like(q_d), last.state.imu_quat)
            q_d = sag_precompensated(
                q_d,
                self._gravity_model.gravity_torques(),
                weights[0],
                weights[1],
                profiles.position.kp,
                profiles.joint_impedance.stiffness,
            )
        targets = ControlTargets(q_d, np.zeros_like(q_d), cmd_pos, rot)
        return OperatorCommand(targets, profiles, weights, self._wb, EXPERTS.index(seg.expert))

    # -- helpers for scripts -------------------------------------------------------------------
    @staticmethod
    def world_to_pelvis(session: ControlSession, point: ArrayLike) -> np.ndarray:
        p, r = pelvis_pose(session)
        return r.T @ (np.asarray(point, dtype=float) - p)
