"""A control session: the 500 Hz loop that joins an operator to the robot.

Operators (the teleop page, a scripted expert, a policy) send `OperatorCommand`s at their
own rate; `ControlSession.step()` runs one control tick: read the robot, hand the latest
command to the HMC-Controller (and the whole-body commands to the lower body), send the
controller's `MotorCommand`, advance the robot, and pass a `TickRecord` to every
listener (recorder, UI, plots). While the controller is in damping (its watchdog found no
fresh command, or an e-stop) the lower body gets the last whole-body command with zero base
velocity: an operator who has gone silent does not leave the robot walking. The
controller sees only `RobotState`; the simulator's
ground truth (true palm forces, task status) is added to the record, labelled as truth,
for recording, the UI overlay and evaluation.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hmc_app.control import EXPERTS, ControlTargets, ExpertProfiles, MetaController, MetaControllerConfig, check_weights
from hmc_app.errors import ConfigError
from hmc_app.robot.robot_interface import MotorCommand, RobotState
from hmc_app.robot.robot_model import RobotModel
from hmc_app.sim.sim_robot import SimRobot
from hmc_app.sim.simulation import Simulation
from hmc_app.sim.tasks.task import TaskStatus
from hmc_app.sim.whole_body import WholeBodyCommand

__all__ = ["OperatorCommand", "TickRecord", "ControlSession", "SESSION_CAMERA_OWNER", "SCENE_EVERY"]

#: The owner of the camera request made by `ControlSession(camera_every=...)`.
SESSION_CAMERA_OWNER = "session"
#: Ticks between the scene states a `TickRecord` carries (10: 50 Hz at the 2 ms tick), what a
#: recording's ``/truth/scene`` holds.
SCENE_EVERY = 10


@dataclass(frozen=True)
class OperatorCommand:
    """What an operator sends: expert targets and profiles, blend weights (on the simplex,
    `EXPERTS` order), the lower-body command, and `modality`: the expert the operator chose
    (an index into `EXPERTS`; the router's training target)."""

    targets: ControlTargets
    profiles: ExpertProfiles = field(default_factory=ExpertProfiles)
    weights: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    whole_body: WholeBodyCommand = field(default_factory=WholeBodyCommand)
    modality: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "weights", check_weights(self.weights))
        if not 0 <= int(self.modality) < len(EXPERTS):
            raise ConfigError(f"OperatorCommand.modality must index EXPERTS (0..{len(EXPERTS) - 1})")


@dataclass(frozen=True)
class TickRecord:
    """One control tick. `state` and `motor` are what the robot reported and was sent;
    `command` the operator command in force (None before the first); `weights` the
    controller's filtered blend weights; `palm_wrench_estimate` (2, 6) the sensorless
    estimate of the environment's wrench on each palm [N, N m]; `palm_force_truth` (2, 3)
    the simulator's true contact force on each hand [N] (ground truth, not available on a
    real robot); `mode` the controller mode; `task` the task status when sampled (every
    `status_every` ticks), else None; `scene_qpos` the simulator's whole joint state at the
    reading (`Simulation.scene_qpos`, ground truth) every `SCENE_EVERY` ticks, else None."""

    tick: int
    state: RobotState
    motor: MotorCommand
    command: OperatorCommand | None
    weights: np.ndarray
    palm_wrench_estimate: np.ndarray
    palm_force_truth: np.ndarray
    mode: str
    task: TaskStatus | None
    scene_qpos: np.ndarray | None = None


class ControlSession:
    """Runs `sim` under the HMC-Controller. `command()` may be called from another thread
    (the web server); `step()` runs on the loop's thread. `status_every`: ticks between task
    status samples; `camera_every`: ticks between head-camera images (0: none), the
    session's own camera request.

    Head-camera rate: several owners may want images at once (a recording, a policy, the
    session's creator). Each states its own rate with `request_camera(owner, every)` and
    withdraws it with `release_camera(owner)`; the camera renders at the fastest request
    (the smallest `every`), so every owner gets an image at least as often as it asked, and
    one owner's release never stops another's images. An owner that predicts from the
    image of the very tick it acts on (a policy) asks with ``same_tick=True``: while such a
    request stands, images are rendered on the loop's thread in the tick itself; otherwise,
    with ``camera_process=True`` (the page's real-time loop), they are rendered off the
    loop (`hmc_app.sim.camera_process`) and arrive a few ticks later stamped with their
    tick's time (`RobotState.rgb_time`). Thread-safe."""

    def __init__(
        self,
        sim: Simulation,
        *,
        config: MetaControllerConfig = MetaControllerConfig(),
        status_every: int = 10,
        camera_every: int = 0,
        camera_process: bool = False,
    ) -> None:
        self.sim = sim
        self.robot = SimRobot(sim, camera_process=camera_process)
        self.model = RobotModel(sim.model)
        self.controller = MetaController(self.model, config, control_dt=sim.control_dt)
        self.status_every = max(1, int(status_every))
        self.listeners: list[Callable[[TickRecord], object]] = []  # return values are ignored
        self._lock = threading.Lock()
        self._camera_requests: dict[str, int] = {}
        self._same_tick: set[str] = set()  # owners that need the image of the tick itself
        self._camera_every = 0
        self._camera_same_tick = False
        self.request_camera(SESSION_CAMERA_OWNER, max(0, int(camera_every)))
        self._pending: OperatorCommand | None = None
        self._command: OperatorCommand | None = None
        self._whole_body_sent: WholeBodyCommand | None = None
        self._base_stopped = False
        self._tick = 0
        self.last: TickRecord | None = None

    # -- operator side -------------------------------------------------------------------
    def command(self, cmd: OperatorCommand) -> None:
        """Queue a command for the next tick (thread-safe)."""
        if not isinstance(cmd, OperatorCommand):
            raise ConfigError("ControlSession.command takes an OperatorCommand")
        with self._lock:
            self._pending = cmd

    def hold_command(self) -> OperatorCommand:
        """A command that holds the robot where it is now (the controller's bumpless
        targets), with the whole-body command in force."""
        state = self.robot.read()
        self.model.update(state.q, state.dq, state.imu_quat)
        from hmc_app.control.hand_kinematics import HandKinematics

        hands = HandKinematics()
        hands.update(self.model, state.dq)
        targets = ControlTargets(state.q.copy(), np.zeros_like(state.q), hands.position.copy(), hands.rotation.copy())
        wb = self._command.whole_body if self._command else self.sim.whole_body.command
        return OperatorCommand(targets, ExpertProfiles(), np.array([0.0, 1.0, 0.0, 0.0]), wb, 1)

    # -- head camera ----------------------------------------------------------------------
    def request_camera(self, owner: str, every: int, *, same_tick: bool = False) -> None:
        """`owner` wants a head-camera image every `every` ticks (0 withdraws its request),
        with ``same_tick`` in the tick it was taken in; a second request from the same
        owner replaces its first."""
        every = int(every)
        if every < 0:
            raise ConfigError(f"camera request every {every} ticks: must be >= 0")
        owner = str(owner)
        with self._lock:
            self._same_tick.discard(owner)
            if every:
                self._camera_requests[owner] = every
                if same_tick:
                    self._same_tick.add(owner)
            else:
                self._camera_requests.pop(owner, None)
            self._camera_every = min(self._camera_requests.values(), default=0)
            self._camera_same_tick = bool(self._same_tick)

    def release_camera(self, owner: str) -> None:
        """Withdraw `owner`'s camera request (nothing happens if it has none)."""
        self.request_camera(owner, 0)

    @property
    def camera_requests(self) -> dict[str, int]:
        """The requests in force: owner -> ticks between images."""
        with self._lock:
            return dict(self._camera_requests)

    @property
    def camera_every(self) -> int:
        """Ticks between head-camera images in `TickRecord.state.rgb` (0: none): the fastest
        request in force."""
        return self._camera_every

    @camera_every.setter
    def camera_every(self, every: int) -> None:
        """Assigning sets the session's own request (what the constructor argument sets);
        the other owners' requests stay in force."""
        self.request_camera(SESSION_CAMERA_OWNER, max(0, int(every)))

    # -- loop side ----------------------------------------------------------------------
    def reset(self) -> None:
        self.sim.reset()
        self.controller.reset()
        with self._lock:
            self._pending = None
        self._command = None
        self._whole_body_sent = None
        self._base_stopped = False
        self._tick = 0
        self.last = None

    def step(self) -> TickRecord:
        """One control tick."""
        with self._lock:
            pending, self._pending = self._pending, None
        every = self._camera_every
        state = self.robot.read(camera=bool(every) and self._tick % every == 0, same_tick=self._camera_same_tick)
        scene = self.sim.scene_qpos() if self._tick % SCENE_EVERY == 0 else None
        if pending is not None:
            self.controller.set_command(pending.targets, pending.profiles, pending.weights)
            self._command = pending
        motor = self.controller.step(state)
        damping = self.controller.status.mode.startswith("damping")
        if self._command is not None and (pending is not None or damping != self._base_stopped):
            # Only when the command or the damping state changed (not every tick).
            whole_body = self._command.whole_body
            if damping:
                # Watchdog or e-stop: the base stops too (height and waist stay).
                whole_body = dataclasses.replace(whole_body, vx=0.0, vy=0.0, yaw_rate=0.0)
            if whole_body != self._whole_body_sent:
                self.robot.command_whole_body(whole_body)
                self._whole_body_sent = whole_body
            self._base_stopped = damping
        self.robot.write(motor)
        self.robot.step()
        task = self.sim.task_status() if self._tick % self.status_every == 0 else None
        rec = TickRecord(
            self._tick,
            state,
            motor,
            self._command,
            self.controller.weights.copy(),
            self.controller.palm_wrench.copy(),
            self.sim.true_palm_forces(),
            self.controller.status.mode,
            task,
            scene,
        )
        self._tick += 1
        self.last = rec
        for listener in self.listeners:
            listener(rec)
        return rec

    def run(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.sim.control_dt))):
            self.step()
