"""Scripted experts: a skilled teleoperator's script, replayed through the same session.

A `ScriptedExpert` drives a `ControlSession` exactly as the teleop page does: it streams an
`OperatorCommand` at 50 Hz (every `COMMAND_EVERY` = 10 control ticks) with palm pose targets
(pelvis frame), joint targets q_d from the arm/waist IK (`hmc_app.robot.ik.ArmWaistIK`),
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
* ``multi``: switches experts by phase as a skilled operator would (each task says which);
  the weights ramp linearly over `Segment.blend` seconds (default 0.4 s) from the previous
  expert to the next, and the modality id names the expert in charge from the start of the
  ramp.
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

A script is a list of `Segment`s: each moves the palm targets from where the previous one
ended to its own end pose with a minimum-jerk profile over its duration. In free-space
segments (`correct=True`) the operator closes the loop visually: a correction offset
integrates the palm's tracking error (measured by the robot's own kinematics) with a time
constant of `CORRECTION_TIMECONST` = 0.4 s, bounded to 4 cm, and is added to the commanded
targets; in contact segments the correction is frozen, as an operator pressing on a surface
does not chase the hand's deflection.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from hmc_app.control import EXPERTS, CartesianImpedanceProfile, ControlTargets, ExpertProfiles, PositionProfile
from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import COMPLIANT_CARTESIAN_ROT_STIFFNESS, COMPLIANT_CARTESIAN_STIFFNESS
from hmc_app.robot.ik import ArmWaistIK
from hmc_app.session import ControlSession, OperatorCommand
from hmc_app.sim.whole_body import WholeBodyCommand, waist_joint_targets
from hmc_app.vocabulary import EXPERT_KINDS

__all__ = [
    "KINDS",
    "Segment",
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
    """One phase of a script.

    name: phase name (recorded in `ScriptedExpert.phase`); duration [s]; palm_position (2, 3)
    and palm_rotation (2, 3, 3): palm targets (pelvis frame) reached at the segment's end;
    expert: the expert in charge (an `EXPERTS` name); profiles: the full `ExpertProfiles` in
    force; blend: weight ramp time [s] from the previous expert; whole_body: the lower-body
    command (None: keep the previous one); correct: apply the operator's visual
    correction (True: all axes; a (x, y, z) mask of pelvis axes: only those, e.g. the height
    of a lifted object); stop_when: optional stage name that ends the segment early once reached.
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
    stop_when: str | None = None

    def __post_init__(self) -> None:
        if self.expert not in EXPERTS:
            raise ConfigError(f"Segment.expert must be one of {', '.join(EXPERTS)}; got {self.expert!r}")
        if not self.duration > 0:
            raise ConfigError("Segment.duration must be positive")
        object.__setattr__(self, "palm_position", np.array(self.palm_position, dtype=float).reshape(2, 3))
        object.__setattr__(self, "palm_rotation", np.array(self.palm_rotation, dtype=float).reshape(2, 3, 3))


def _one_hot(expert: str) -> np.ndarray:
    w = np.zeros(len(EXPERTS))
    w[EXPERTS.index(expert)] = 1.0
    return w


class ScriptedExpert(ABC):
    """Base of the per-task scripts. Subclasses set `task_name` and implement `perceive`
    (the noisy privileged estimate) and `script` (the segments for this kind).

    kind: ``"position"``, ``"multi"`` or ``"compliant"``; seed: the episode seed (noise stream);
    noise_scale: multiplies the perception noise (0: exact state, for debugging).
    """

    task_name: ClassVar[str]

    def __init__(self, kind: str, *, seed: int = 0, noise_scale: float = 1.0) -> None:
        if kind not in KINDS:
            raise ConfigError(f"unknown expert kind {kind!r}; valid: {', '.join(KINDS)}")
        if not np.isfinite(noise_scale) or noise_scale < 0:
            raise ConfigError("noise_scale must be a non-negative number")
        self.kind = kind
        self.seed = int(seed)
        self.noise_scale = float(noise_scale)
        self.rng = np.random.default_rng([self.seed, NOISE_STREAM])
        self.ik = ArmWaistIK()
        self.segments: list[Segment] = []
        self.phase: str | None = None
        #: Names of the segments entered so far, in order (every one, even one ended early).
        self.phases: list[str] = []
        self.finished = False
        self.estimate: dict[str, Any] = {}  # per task: arrays [m] (pelvis frame) and scalars, by name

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
        """The segments of this episode for `self.kind`, from the start palm targets."""

    # -- running ---------------------------------------------------------------------------
    def reset(self, session: ControlSession) -> None:
        """Plan the episode from the session's current state."""
        hold = session.hold_command()
        self._start = hold.targets
        self._wb = hold.whole_body
        self.ik.reset(hold.targets.q_d)
        self.estimate = self.perceive(session)
        self.segments = self.script(session, hold.targets)
        if not self.segments:
            raise ConfigError(f"{type(self).__name__} produced no segments")
        self._k = -1
        self._t0 = session.sim.time
        self._seg_start = self._t0
        self._from_pos = hold.targets.palm_position.copy()
        self._from_rot = hold.targets.palm_rotation.copy()
        single = self._single_expert()  # None exactly for the multi kind
        self._weights_from = hold.weights.copy() if single is None else _one_hot(single)
        self._weights_to = self._weights_from.copy()
        self._correction = np.zeros((2, 3))
        self.finished = False
        self.phases = []
        self._advance(session.sim.time)

    def _advance(self, now: float) -> None:
        if self._k >= 0:
            seg = self.segments[self._k]
            self._from_pos, self._from_rot = self._targets_at(seg, 1.0)
            self._weights_from = self._weights_now(now)
        self._k += 1
        if self._k >= len(self.segments):
            self._k = len(self.segments) - 1
            self.finished = True
            return
        seg = self.segments[self._k]
        self._seg_start = now
        self.phase = seg.name
        self.phases.append(seg.name)
        self._weights_to = _one_hot(self._expert(seg))
        if seg.whole_body is not None:
            self._wb = seg.whole_body

    def _single_expert(self) -> str | None:
        """The one expert of a single-expert kind (None for ``multi``)."""
        return {"position": "position", "compliant": "cartesian_impedance"}.get(self.kind)

    def _expert(self, seg: Segment) -> str:
        return self._single_expert() or seg.expert

    def _profiles(self, seg: Segment) -> ExpertProfiles:
        if self.kind == "position":
            return dataclasses.replace(seg.profiles, position=PositionProfile())
        if self.kind == "compliant":
            return COMPLIANT_PROFILE
        return seg.profiles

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

    def act(self, session: ControlSession, stages: dict[str, bool] | None = None) -> OperatorCommand:
        """The operator command for now (call every `COMMAND_EVERY` ticks). `stages`: the
        latest task stage flags (for segments that end early on a stage)."""
        now = session.sim.time
        seg = self.segments[self._k]
        while not self.finished and (
            now - self._seg_start >= seg.duration - 1e-9 or (seg.stop_when and stages and stages.get(seg.stop_when))
        ):
            self._advance(now)
            seg = self.segments[self._k]
        s = 1.0 if self.finished else (now - self._seg_start) / seg.duration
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
        expert = self._expert(seg)
        weights = self._weights_now(now)
        targets = ControlTargets(q_d, np.zeros_like(q_d), cmd_pos, rot)
        return OperatorCommand(targets, self._profiles(seg), weights, self._wb, EXPERTS.index(expert))

    # -- helpers for scripts -------------------------------------------------------------------
    @staticmethod
    def world_to_pelvis(session: ControlSession, point: ArrayLike) -> np.ndarray:
        p, r = pelvis_pose(session)
        return r.T @ (np.asarray(point, dtype=float) - p)
