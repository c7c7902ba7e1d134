"""Policy rollouts: a trained policy drives the robot through the HMC-Controller.

`PolicyOperator` is an operator like the teleop page or a scripted expert: every
`1 / rate` seconds (the dataset's policy rate) it builds the observation exactly as the
dataset builder did (head image resized to the policy's resolution; proprioception q, dq,
IMU, estimated palm wrenches), asks the policy for an action and sends the decoded
`OperatorCommand` to the `ControlSession`.

Decoding the unified action (`decode_action`): the shared fields (palm pose targets, the 17
joint targets) come from the router-blended action; each expert's profile from its own
head; the weights from the router (soft, or argmax for the "w/o soft routing" ablation);
the whole-body command from the WBC head. Predicted values are brought into the ranges the
controller accepts (non-negative gains, 0/1 selections, orthonormal frames, the stand-in's
height and waist limits) before they are validated, so a policy's slightly-off output never
becomes a rejected command.
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from hmc_app.control import (
    EXPERTS,
    CartesianImpedanceProfile,
    ControlTargets,
    ExpertProfiles,
    HybridForcePositionProfile,
    JointImpedanceProfile,
    MetaControllerConfig,
    PositionProfile,
)
from hmc_app.dataset.action_layout import ACTION_LAYOUT, rotation_from_6d
from hmc_app.dataset.episode_samples import resize_image
from hmc_app.errors import ConfigError, HmcError
from hmc_app.policy.hmc_policy import HMCPolicy
from hmc_app.session import ControlSession, OperatorCommand, TickRecord
from hmc_app.sim.whole_body import BASE_HEIGHT_RANGE, WholeBodyCommand

__all__ = [
    "PolicyOperator",
    "decode_action",
    "RolloutResult",
    "rollout_operator",
    "run_rollout",
    "execute_steps",
    "ensemble_coefficient",
    "load_routed",
]

#: Latest actions whose timing and frame age a `PolicyOperator` keeps.
HISTORY = 100_000


def _field(vector: np.ndarray, name: str) -> np.ndarray:
    f = ACTION_LAYOUT[name]
    return np.asarray(vector[f.slice], dtype=float).reshape(f.shape)


def decode_action(blended: np.ndarray, per_expert: np.ndarray, weights: np.ndarray, wbc: np.ndarray) -> OperatorCommand:
    """An OperatorCommand from one step of policy output: blended (A,), per_expert (E, A),
    weights (E,), wbc (7,), all de-normalised."""
    e = {name: per_expert[i] for i, name in enumerate(EXPERTS)}
    targets = ControlTargets(
        _field(blended, "q_d"),
        palm_position=_field(blended, "palm_position"),
        palm_rotation=rotation_from_6d(_field(blended, "palm_rotation_6d")),
    )
    nn = lambda x: np.maximum(x, 0.0)  # noqa: E731
    profiles = ExpertProfiles(
        position=PositionProfile(nn(_field(e["position"], "position.kp")), nn(_field(e["position"], "position.kd"))),
        joint_impedance=JointImpedanceProfile(
            nn(_field(e["joint_impedance"], "joint_impedance.stiffness")),
            nn(_field(e["joint_impedance"], "joint_impedance.damping")),
        ),
        cartesian_impedance=CartesianImpedanceProfile(
            stiffness=nn(_field(e["cartesian_impedance"], "cartesian_impedance.stiffness")),
            damping=nn(_field(e["cartesian_impedance"], "cartesian_impedance.damping")),
        ),
        hybrid=HybridForcePositionProfile(
            task_frame=rotation_from_6d(_field(e["hybrid"], "hybrid.task_frame_6d")),
            force_selection=np.round(np.clip(_field(e["hybrid"], "hybrid.force_selection"), 0, 1)),
            force=_field(e["hybrid"], "hybrid.force"),
            stiffness=nn(_field(e["hybrid"], "hybrid.stiffness")),
            damping=nn(_field(e["hybrid"], "hybrid.damping")),
        ),
    )
    w = np.clip(np.asarray(weights, dtype=float), 0.0, None)
    w = w / w.sum() if w.sum() > 0 else np.array([1.0, 0, 0, 0])
    vx, vy, yaw_rate, height, roll, pitch, yaw = (float(x) for x in wbc)
    whole_body = WholeBodyCommand(
        vx=float(np.clip(vx, -0.5, 0.5)),
        vy=float(np.clip(vy, -0.5, 0.5)),
        yaw_rate=float(np.clip(yaw_rate, -1.0, 1.0)),
        base_height=float(np.clip(height, *BASE_HEIGHT_RANGE)),
        waist_roll=float(np.clip(roll, -0.52, 0.52)),
        waist_pitch=float(np.clip(pitch, -0.52, 0.52)),
        waist_yaw=float(np.clip(yaw, -2.6, 2.6)),
    )
    return OperatorCommand(targets, profiles, w, whole_body, int(np.argmax(w)))


def execute_steps(policy: HMCPolicy, execute: int | None) -> int:
    """Chunk steps played before re-planning: the whole chunk by default, as ACT plays its
    chunks without temporal ensembling. (Re-planning every few steps lets a policy trained
    on slow, quasi-static demonstrations stall: once the hand rests, its next target is
    read from where the hand is, and the lift stops short.)"""
    n = policy.config.chunk if execute is None else int(execute)
    if not 1 <= n <= policy.config.chunk:
        raise ConfigError(f"--execute must be between 1 and the policy's chunk ({policy.config.chunk}), got {execute}")
    return n


def ensemble_coefficient(ensemble: float | None, execute: int | None) -> float | None:
    """A checked temporal-ensembling coefficient m (None: chunks are played, not ensembled).
    Ensembling predicts at every step, so it does not combine with `execute`."""
    if ensemble is None:
        return None
    m = float(ensemble)
    if not 0.0 <= m <= 10.0:
        raise ConfigError(f"--ensemble must be a coefficient between 0 and 10 (ACT uses 0.01), got {ensemble}")
    if execute is not None:
        raise ConfigError("--ensemble predicts a chunk at every step; it does not combine with --execute")
    return m


class PolicyOperator:
    """Drives a `ControlSession` with a policy at `rate` Hz (the session must render the
    head camera every `ticks_per_action` ticks, times `execute` when chunks are played).

    execute: chunk steps played before predicting again (default: the whole chunk);
    ensemble: ACT's temporal ensembling coefficient m instead (a chunk predicted at every
    step, overlapping predictions averaged with weights exp(-m i), i = 0 the oldest);
    threads: torch threads for this process (None: leave them). One by default: a single
    observation gains nothing from more, and OpenMP threads that spin against the simulation
    (and anything else on a small machine) slowed each prediction of `hmc rollout
    --ensemble` from 7 to 58 ms on a 2-core CPU.

    Head camera: the operator owns its images. It asks the session for a frame every
    prediction (`ControlSession.request_camera` as `camera_owner`; every action with
    `frame_every_action`, for an operator on another thread that acts a few ticks late, as
    the teleop page's) and keeps the latest from a session listener (`watch`), so the
    renderer stays on the thread that steps the session. It never predicts from a blank
    image: `act` before the first frame is an error (`step` holds the posture until one
    arrives). `close()` withdraws the request and the listener."""

    def __init__(
        self,
        policy: HMCPolicy,
        session: ControlSession,
        *,
        rate: float = 25.0,
        execute: int | None = None,
        ensemble: float | None = None,
        threads: int | None = 1,
        camera_owner: str = "policy",
        frame_every_action: bool = False,
    ) -> None:
        if threads is not None:
            torch.set_num_threads(int(threads))
        self.policy = policy.eval()
        self.session = session
        self.ticks_per_action = max(1, int(round(1.0 / (rate * session.sim.control_dt))))
        self.ensemble = ensemble_coefficient(ensemble, execute)
        self.execute = execute_steps(policy, execute)
        self.image_size = policy.config.image_size
        self._image = np.zeros((self.image_size, self.image_size, 3), dtype=np.uint8)
        self._has_image = False
        self.last_weights = np.array([1.0, 0, 0, 0])
        self.last_stiffness = 0.0
        #: Actions taken so far.
        self.actions = 0
        #: Wall time [s] of each of the latest actions (bounded: the page's policy mode
        #: runs for as long as the user lets it).
        self.inference_seconds: deque[float] = deque(maxlen=HISTORY)
        self.start_time = float(session.sim.time)  # the policy's episode time counts from here
        #: Per predicted chunk (the latest `HISTORY`), the age [ticks] of the head-camera
        #: frame it was predicted from.
        self.image_ages: deque[int] = deque(maxlen=HISTORY)
        self._image_tick = -1
        #: The head-camera image (the policy's resolution) its last chunk was predicted from.
        self.last_frame: np.ndarray | None = None
        self._next_act: int | None = None  # tick of the next action (None: act at the next tick)
        policy.reset()
        self.camera_owner = str(camera_owner)
        self.camera_every = self.ticks_per_action * (1 if frame_every_action else self.predict_every)
        session.request_camera(self.camera_owner, self.camera_every, same_tick=True)
        session.listeners.append(self.watch)

    def close(self) -> None:
        """Withdraw the camera request and the frame listener (the session drives on)."""
        self.session.release_camera(self.camera_owner)
        if self.watch in self.session.listeners:
            self.session.listeners.remove(self.watch)

    @property
    def has_image(self) -> bool:
        """A head-camera frame has been seen (the policy never predicts from a blank one)."""
        return self._has_image

    @property
    def predict_every(self) -> int:
        """Actions between chunk predictions (1 when ensembling)."""
        return 1 if self.ensemble is not None else self.execute

    def watch(self, rec: TickRecord) -> None:
        """The session listener that keeps the latest head-camera frame (an operator acting
        from another thread may not see the tick that carried it)."""
        if rec.state.rgb is not None:
            self._image = resize_image(rec.state.rgb, self.image_size)
            self._has_image = True
            self._image_tick = rec.tick

    def observe(self, rec: TickRecord | None) -> dict[str, torch.Tensor]:
        """The policy's observation from the latest tick (or the robot's state before the
        first), with the latest head-camera frame (blank before the first: see `has_image`)."""
        state = rec.state if rec is not None else self.session.robot.read()
        wrench = rec.palm_wrench_estimate if rec is not None else np.zeros((2, 6))  # no tick yet: see `step`
        parts = [state.q, state.dq, state.imu_quat, state.imu_gyro, wrench[0], wrench[1]]
        if self.policy.config.time_input:
            parts.append([float(state.time) - self.start_time])
        proprio = np.concatenate(parts).astype(np.float32)
        return {"image": torch.from_numpy(self._image.copy()), "proprio": torch.from_numpy(proprio)}

    def act(self, rec: TickRecord | None) -> OperatorCommand:
        """The policy's command for the tick of `rec`. Raises `HmcError` before the first
        head-camera frame (wait for `has_image`)."""
        t0 = time.perf_counter()
        obs = self.observe(rec)
        if not self._has_image:
            raise HmcError(
                "the policy has no head-camera frame yet: step the session until `has_image` "
                f"(it asked for one every {self.camera_every} ticks)"
            )
        if self.ensemble is not None or not self.policy.queued:
            self.image_ages.append((rec.tick if rec is not None else 0) - self._image_tick)
            self.last_frame = self._image  # `watch` replaces the array, never writes into it
        out = self.policy.select_action(obs, execute=self.execute, ensemble=self.ensemble)
        self.inference_seconds.append(time.perf_counter() - t0)
        self.actions += 1
        if rec is not None:
            # On the grid of the first action, so that an operator that sees ticks late still
            # acts at `rate` on average; more than a period late (a stall), from this tick.
            nxt = (rec.tick if self._next_act is None else self._next_act) + self.ticks_per_action
            self._next_act = nxt if nxt > rec.tick else rec.tick + self.ticks_per_action
        cmd = decode_action(
            out["action"].numpy(), out["expert_actions"].numpy(), out["weights"].numpy(), out["wbc"].numpy()
        )
        self.last_weights = cmd.weights
        self.last_stiffness = float(cmd.profiles.cartesian_impedance.stiffness[1, :3].mean())
        return cmd

    def step(self) -> TickRecord:
        """One control tick; a new policy action every `ticks_per_action` ticks, the first at
        the first tick the operator sees. On a fresh session the actions fall on the ticks
        that are multiples of `ticks_per_action`, the ticks whose record carries the head
        camera frame when the session renders it every `ticks_per_action` (times `execute`)
        ticks, so every chunk is predicted from a frame of its own tick, as in the dataset.

        A session that has not ticked yet first holds its posture for one tick: a dataset's
        first sample carries the force estimator's first estimate, which only a tick gives,
        and a first observation with zeros in its place is one the policy never saw (the
        contact signal; a wipe policy's first chunk went astray on it and never recovered)."""
        rec = self.session.last
        if rec is None or not self._has_image:
            self.session.command(self.session.hold_command())
            return self.session.step()
        if self.due(rec):
            self.session.command(self.act(rec))
        return self.session.step()

    def resume(self) -> None:
        """Act at the next tick the operator sees (after a pause: a takeover on the page)."""
        self._next_act = None

    def due(self, rec: TickRecord) -> bool:
        """Whether the tick of `rec` is due a new action: the first tick the operator acts
        on, then every `ticks_per_action` simulation ticks from it (paced by the simulation's
        clock, not the caller's: the page's operator thread runs on wall time, and a
        simulation slower than real time must still see the policy's 25 Hz; an action taken
        a few ticks late does not delay the next)."""
        return self._next_act is None or rec.tick >= self._next_act


def load_routed(checkpoint, routing: str | None = None) -> tuple[HMCPolicy, MetaControllerConfig | None]:
    """A checkpoint's policy and the controller configuration its rollouts run under, for a
    routing of `hmc_app.policy.config.ROUTINGS` (None: the checkpoint's own router, the
    controller's defaults). "hard" is the router's argmax with the controller's hard switch
    (one-hot weights, no weight filter); the other routings leave the controller alone."""
    from hmc_app.policy.checkpoint import load_policy

    if routing != "hard":
        return load_policy(checkpoint, router=routing), None
    policy = load_policy(checkpoint, router="argmax")
    return policy, MetaControllerConfig(hard_switch=True).reading(policy.config.estimate)


@dataclass(frozen=True)
class RolloutResult:
    """success, failure reason, stage flags, simulated duration [s], mean policy latency [ms],
    the task's metrics at the end (ground truth: e.g. the wipe's erased_fraction)."""

    task: str
    variation: str
    seed: int
    success: bool
    failure: str | None
    stages: dict
    duration: float
    inference_ms: float
    metrics: dict = dataclasses.field(default_factory=dict)


def rollout_operator(
    policy: HMCPolicy,
    sim,
    *,
    rate: float = 25.0,
    execute: int | None = None,
    ensemble: float | None = None,
    controller: MetaControllerConfig | None = None,
) -> PolicyOperator:
    """A fresh `ControlSession` on `sim` and the `PolicyOperator` that drives it.

    The policy looks at the camera only when it predicts a new chunk (every `execute`
    actions; every action when ensembling), so the head camera renders at that rate, on the
    ticks the predictions fall on (see `PolicyOperator.step`): each chunk sees a frame of
    its own tick, as a dataset sample does, at a fraction of the cost of rendering every
    action. controller: the HMC-Controller's configuration (default: its defaults, with the
    palm-wrench solve and the observer gain the policy was trained on)."""
    config = controller or MetaControllerConfig().reading(policy.config.estimate)
    session = ControlSession(sim, config=config)
    return PolicyOperator(policy, session, rate=rate, execute=execute, ensemble=ensemble)


def run_rollout(
    policy: HMCPolicy,
    task: str,
    *,
    variation: str = "seen",
    seed: int = 0,
    rate: float = 25.0,
    execute: int | None = None,
    ensemble: float | None = None,
    max_seconds: float | None = None,
    record_to: str | None = None,
    controller: MetaControllerConfig | None = None,
) -> RolloutResult:
    """One episode of `policy` on a task scene until success, failure or the time limit;
    `execute`: chunk steps played before the policy predicts again (default: the chunk);
    `ensemble`: temporal ensembling instead (see `PolicyOperator`); `controller`: the
    HMC-Controller's configuration (default: its defaults, with the policy's palm-wrench
    solve)."""
    from hmc_app.sim.simulation import Simulation

    sim = Simulation(task, variation=variation, seed=seed)
    operator = rollout_operator(policy, sim, rate=rate, execute=execute, ensemble=ensemble, controller=controller)
    session = operator.session
    recorder = None
    if record_to is not None:
        from hmc_app.record import EpisodeMeta, EpisodeRecorder

        recorder = EpisodeRecorder(record_to, meta=EpisodeMeta.from_session(session, source="policy")).attach(session)
    limit = min(sim.task.time_limit, max_seconds or sim.task.time_limit)
    status = sim.task_status()
    refused = None
    try:
        while sim.time < limit:
            try:
                rec = operator.step()
            except HmcError as exc:  # the policy's action was refused (non-finite, overflow): a failed trial
                refused = f"policy action refused: {exc}"
                status = sim.task_status()
                break
            if rec.task is not None and rec.task.done:
                status = rec.task
                break
        else:
            status = sim.task_status()
    finally:
        if recorder is not None:
            recorder.close(success=status.success, stages=status.stages)
        session.robot.close()  # the head camera's GL context, now, not when another trial's is current
    ms = 1e3 * float(np.mean(operator.inference_seconds)) if operator.inference_seconds else 0.0
    return RolloutResult(
        task,
        variation,
        seed,
        bool(status.success) and refused is None,
        refused or status.failure,
        dict(status.stages),
        sim.time,
        ms,
        {str(k): float(v) for k, v in status.metrics.items()},
    )
