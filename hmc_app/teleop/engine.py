"""The headless core of the teleop page: simulation, control session, IK and operator state.

`TeleopEngine` is everything the page drives, without the page: tests and the benchmark use
it directly. Per operator tick (50 Hz, `operator_tick`):

1. the world-frame hand targets (gizmos) are mapped into the pelvis frame with the pelvis
   pose of the latest snapshot: p_pelvis = R_wp^T (p_world - x_wp), R_pelvis = R_wp^T R_world;
2. mink IK (`ArmWaistIK`) turns them, with the waist posture from the head gizmo / waist
   sliders, into q_d for the joint-space experts; the Cartesian experts get the pelvis-frame
   palm targets themselves;
   gravity sag pre-compensation: the position expert has no gravity term, so it settles at
   q = q_d - tau_g/Kp; with blend weights g the joint-space experts together settle at
   (g_p Kp + g_j Kq) (q_d - q) = g_p tau_g, so q_d = q_ik + g_p tau_g(q_ik) / (g_p Kp + g_j Kq)
   makes the palm land where the IK put it in every blend (tau_g from the robot-side model
   at q_ik with the pelvis orientation of the snapshot);
3. the blend moves on (`OperatorState.advance`), and one `OperatorCommand` goes to
   `ControlSession.command` (thread-safe; the 500 Hz loop picks it up at its next tick).

The page calls `page_tick(drive)` instead: an operator tick only while a tab drives (see
`hmc_app.teleop.heartbeat`), and a snap of the targets to the hands before the first tick
after a pause, so control resumes from the current state without a jump.

Policy mode (`start_policy`): the policy acts on the 500 Hz loop's thread, before the tick
it is due (`PolicyOperator.due`, 25 Hz of simulated time), from that tick's state and a
head-camera frame rendered on it, exactly as `hmc rollout` plays it, however late the
operator thread runs on a busy machine; it acts only while the page drives (a stalled tab
stops it as it stops the gizmos).

Script mode (`start_script`): the task's scripted expert (`hmc_app.demos`) drives the robot
from the loop's thread, an operator command every `COMMAND_EVERY` ticks, as `hmc demos` runs
it; `phase` tells the page which phase of its phase table runs now, by which expert, and
what sensed event began it, and `on_phase` callbacks hear every phase change (the page's
recorder writes them as ``phase`` events); `on_give_up` callbacks hear, once, that the
script's operator gave up (a ``gave_up`` event).

The 500 Hz loop runs in `SimRunner`'s thread; nothing here writes MjData. The IK also keeps
the hands out of the static furniture: every static box of the scene becomes an IK obstacle,
placed in the pelvis frame each tick.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from hmc_app.control import EXPERTS, ControlTargets
from hmc_app.control.position_controller import sag_precompensated
from hmc_app.demos.scripted_expert import COMMAND_EVERY
from hmc_app.errors import ConfigError, HmcError
from hmc_app.robot.g1_description import build_g1_spec
from hmc_app.robot.ik import ArmWaistIK, IKObstacle
from hmc_app.robot.robot_model import RobotModel
from hmc_app.robot.self_contact import SelfContactCheck
from hmc_app.session import ControlSession, OperatorCommand
from hmc_app.sim.simulation import Simulation
from hmc_app.sim.whole_body import waist_joint_targets
from hmc_app.teleop.latency import LatencyTrace
from hmc_app.teleop.loop_priority import LOOP_PRIORITY
from hmc_app.teleop.operator_state import OperatorState
from hmc_app.teleop.runner import RateMeter, SceneSnapshot, SimRunner
from hmc_app.vocabulary import PalmEstimate

if TYPE_CHECKING:  # torch loads only when policy mode starts
    from hmc_app.demos.scripted_expert import PhaseChange, ScriptedExpert
    from hmc_app.policy.rollout import PolicyOperator

__all__ = ["TeleopEngine", "OPERATOR_RATE"]

#: Operator command and IK rate [Hz].
OPERATOR_RATE = 50.0
#: The owner name of policy mode's head-camera request (`ControlSession.request_camera`).
POLICY_CAMERA_OWNER = "policy"
#: A snap keeps the commanded waist angles while each is within this of the measured one
#: [rad] (about 1.1 deg): the waist tracks its command to a few milliradians, and setting
#: the command to the measurement on every stall/resume of a slow page churned the
#: whole-body command (and the recording) with changes a viewer never asked for.
WAIST_SNAP_TOLERANCE = 0.02


def _static_boxes(model: mujoco.MjModel, data: mujoco.MjData) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, half size, world position, world rotation) of every static colliding box."""
    out = []
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX or model.body_weldid[model.geom_bodyid[g]] != 0:
            continue
        if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0:
            continue
        out.append(
            (f"g{g}", model.geom_size[g].copy(), data.geom_xpos[g].copy(), data.geom_xmat[g].reshape(3, 3).copy())
        )
    return out


class TeleopEngine:
    """task, variation, seed, robot_xml: the scene (as `Simulation` takes them);
    realtime: pace the background loop to the wall clock."""

    def __init__(
        self,
        task: str = "wipe_table",
        *,
        variation: str = "seen",
        seed: int = 0,
        robot_xml: str | None = None,
        realtime: bool = True,
        loop_priority: int = LOOP_PRIORITY,
    ) -> None:
        self.robot_xml = robot_xml
        self.realtime = realtime
        self.loop_priority = int(loop_priority)  # SCHED_FIFO of the loop thread (`loop_priority`; 0: none)
        self.lock = threading.RLock()  # held while the scene is rebuilt
        self.ik_time = RateMeter()
        self.command_rate = RateMeter()
        self.ik_seconds = 0.0  # last IK solve [s]
        self.last_command: OperatorCommand | None = None
        self.last_error: str | None = None  # the page's last operator-tick or render failure (shown in its status)
        self.on_snap: list = []  # callbacks after snap_to_hands (the gizmos follow)
        self.on_rebuild: list = []  # callbacks after a new scene is built
        self.policy: PolicyOperator | None = None  # while policy mode is on
        self.script: ScriptedExpert | None = None  # while script mode is on
        self.on_phase: list = []  # callbacks(PhaseChange) on each phase change of a script
        self.on_give_up: list = []  # callbacks(phase, why) once a script's operator gives up
        self._script_gave_up = False
        self._script_started = False
        self._script_ticks = 0
        self._script_logged = 0
        # The controller's own palm-wrench solve and observer gain, while a policy's are in use.
        self._page_estimate: PalmEstimate | None = None
        self._paused = True  # no operator tick since the start or the last page tick that did not drive
        self._policy_lock = threading.Lock()  # the loop thread's policy action against start/stop
        self.operator_inputs = 0  # hand-target moves so far (gizmo drags: `set_hand_target`)
        self.latency = LatencyTrace()  # where a hand move's time goes (the status panel)
        self.held_policy: PolicyOperator | None = None  # a policy the operator took over from
        self._refused: tuple | None = None  # (policy, reason) whose action was refused, until cleaned up
        self._needs_snap = False  # the targets snap to the hands at the next operator tick
        self._snapped_in_damping = False  # snap_to_hands ran since the watchdog damped the arms
        self.on_control: list = []  # callbacks(owner, cause) when who drives changes
        self._build(task, variation, seed, previous=None)

    # -- scene -----------------------------------------------------------------------------
    def _build(self, task: str, variation: str, seed: int, *, previous: OperatorState | None) -> None:
        """previous: the operator state before a rebuild, whose settings carry over (None at the start)."""
        self.task_name, self.variation, self.seed = task, variation, int(seed)
        self.sim = Simulation(task, variation=variation, seed=int(seed), robot_xml=self.robot_xml)
        self.session = ControlSession(self.sim, camera_process=self.realtime)  # the page: frames off the loop
        self.runner = SimRunner(self.session, realtime=self.realtime, priority=self.loop_priority)
        self.runner.before_tick.append(self._policy_tick)
        self.session.listeners.append(self.latency.ticked)
        self._gravity_model = RobotModel(self.sim.model)  # the operator thread's own copy
        self._pelvis_body = self.sim.model.body("pelvis").id
        boxes = _static_boxes(self.sim.model, self.sim.data)
        self._obstacles = boxes
        if self.robot_xml:
            from hmc_app.robot.robot_xml import load_robot_spec

            spec = load_robot_spec(self.robot_xml)
        else:
            spec = build_g1_spec()
        if previous is None:  # the robot alone: one check serves every scene of this engine
            self.self_contact = SelfContactCheck(spec)  # the force label's "the arm touches the body"
        self.ik = ArmWaistIK(
            spec,
            dt=1.0 / OPERATOR_RATE,
            obstacles=tuple(IKObstacle(n, (float(size[0]), float(size[1]), float(size[2]))) for n, size, _, _ in boxes),
        )
        wb = self.sim.whole_body.command if hasattr(self.sim.whole_body, "command") else None
        old = previous
        self.operator = OperatorState(self.sim.task.initial_whole_body() if wb is None else wb)
        if old is not None:  # keep the operator's settings (not the targets) across a reset
            for name in (
                "transition_time",
                "joint_stiffness_scale",
                "joint_damping_scale",
                "cartesian_stiffness",
                "cartesian_damping",
                "force",
                "force_axis",
            ):
                setattr(self.operator, name, getattr(old, name))
            if old.direct:
                self.operator.set_direct_weights(old.weights)
            else:
                self.operator.set_mode(old.mode)
                self.operator.hold_weights(self.operator._w_to)
        self.snap_to_hands()

    def rebuild(
        self,
        task: str | None = None,
        variation: str | None = None,
        seed: int | None = None,
        *,
        before_start: Callable[[], object] | None = None,
    ) -> None:
        """A new scene (or the same one reset): stops the loop, builds, restarts it if it ran.
        before_start: called once the new scene is built, before its loop starts (the page
        builds its 3-D view of the new scene there, so that work does not compete with the
        new loop's first ticks for the interpreter)."""
        with self._policy_lock:
            self.policy = None  # policy and script mode end with their scene
            self.held_policy = None
            self.script = None
        with self.lock:
            was_running = self.runner.running
            self.runner.stop()
            self._build(
                task or self.task_name,
                variation or self.variation,
                self.seed if seed is None else seed,
                previous=self.operator,
            )
            if before_start is not None:
                before_start()
            if was_running:
                self.runner.start()
        for cb in self.on_rebuild:
            cb()

    # -- operator side -----------------------------------------------------------------------
    def snapshot(self) -> SceneSnapshot:
        return self.runner.snapshot()

    def snap_to_hands(self) -> None:
        """Hand targets to the palms' current poses, IK to the measured posture, waist to its
        current angles unless the command is already within `WAIST_SNAP_TOLERANCE` of them:
        the next command asks for where the robot is (no jump)."""
        snap = self.runner.snapshot()
        q = self.session.last.state.q if self.session.last is not None else self.sim.upper_qpos()
        for h in range(2):
            self.operator.set_hand_target(h, snap.palm_pos[h], snap.palm_rot[h])
        self.ik.reset(q)
        yaw, roll, pitch = q[:3]
        measured = np.array([roll, pitch, yaw])
        if np.abs(self.operator.waist_rpy - measured).max() > WAIST_SNAP_TOLERANCE:
            self.operator.set_whole_body(waist_rpy=measured)
        last = self.session.last
        self._snapped_in_damping = last is not None and last.mode == "damping: watchdog"
        for cb in self.on_snap:
            cb()

    @property
    def driven(self) -> bool:
        """A script or a policy drives the robot now."""
        return self.policy is not None or self.script is not None

    def set_hand_target(self, hand: int, position, rotation=None) -> None:
        """World-frame palm target (what a gizmo sends); rotation None keeps the current one."""
        self.operator_inputs += 1
        self.latency.input(hand, position, self.runner.snapshot().palm_pos[hand])
        if rotation is None:
            rotation = self.operator.hand_targets()[1][hand]
        self.operator.set_hand_target(hand, position, rotation)

    def pelvis_frame_targets(self, snap: SceneSnapshot | None = None) -> tuple[np.ndarray, np.ndarray]:
        snap = snap or self.runner.snapshot()
        pos_w, rot_w = self.operator.hand_targets()
        r_wp, x_wp = snap.pelvis_rot, snap.pelvis_pos
        return (pos_w - x_wp) @ r_wp, np.einsum("ji,hjk->hik", r_wp, rot_w)

    # -- policy mode ------------------------------------------------------------------------
    def start_policy(self, checkpoint: str, *, ensemble: float | None = None, recording: bool = False) -> str:
        """Let the policy at `checkpoint` drive the robot (the gizmos stop commanding); the
        head camera is rendered at the policy's rate. `ensemble`: ACT's temporal ensembling
        coefficient (a chunk predicted at every action, as `hmc rollout --ensemble`; None:
        each chunk is played whole). The controller estimates the palm wrenches as the policy
        was trained to read them (its `palm_wrench_solve` and `observer_gain`) until
        `stop_policy`; `recording`: a recording is running, whose metadata names the page's
        solve and gain, so a policy of another solve or gain is refused. Returns a one-line
        description."""
        from hmc_app.policy.checkpoint import load_policy, read_meta
        from hmc_app.policy.rollout import PolicyOperator, ensemble_coefficient

        m = ensemble_coefficient(ensemble, None)  # a bad coefficient fails before the policy loads
        policy = load_policy(checkpoint)
        controller = self.session.controller
        estimate, page = policy.config.estimate, controller.config.estimate
        if estimate != page and recording:
            raise ConfigError(
                f"{Path(checkpoint).name} reads palm wrenches of {estimate} and this recording holds ones of "
                f"{page}: stop the recording first"
            )
        with self.lock:
            self.stop_policy(snap=False)
            self.stop_script(snap=False)
            # The policy's proprioception means what it meant in training: its own estimate.
            self._page_estimate = page
            controller.set_estimate(estimate)
            # The simulation thread renders (it owns EGL) a frame every action's period; the
            # first action waits for a tick with a frame, so every action has one of its own.
            op = PolicyOperator(
                policy, self.session, ensemble=m, camera_owner=POLICY_CAMERA_OWNER, frame_every_action=True
            )
            with self._policy_lock:
                self.policy = op
        self._announce("policy", "policy started")
        meta = read_meta(checkpoint)
        playing = "whole chunks" if m is None else f"temporal ensembling m={m:g}"
        return f"{Path(checkpoint).name}: stage {meta.get('stage', '?')}, step {meta.get('step', '?')}, {playing}"

    def _restore_page_estimate(self) -> None:
        """The controller's own palm-wrench solve and observer gain again, after a policy's."""
        if self._page_estimate is not None:
            self.session.controller.set_estimate(self._page_estimate)
            self._page_estimate = None

    def stop_policy(self, *, snap: bool = True) -> None:
        """Back to the gizmos, from where the robot is now (a policy taken over is dropped too)."""
        with self.lock:
            op = getattr(self, "policy", None) or self.held_policy
            if op is None:
                return
            with self._policy_lock:  # no policy action after this
                self.policy = None
                self.held_policy = None
            op.close()  # its camera request only: a recording keeps its images
            self._restore_page_estimate()
            if snap:
                self.snap_to_hands()
        self._announce("operator", "policy stopped")

    def take_over(self, cause: str = "take over") -> bool:
        """The operator takes control from the driving policy, from where the robot is (the
        targets snap to the hands first: no jump); the policy is kept, with its episode
        clock, for `hand_back`. False when no policy drives."""
        with self.lock:
            op = self.policy
            if op is None:
                return False
            with self._policy_lock:
                self.policy = None
                self.held_policy = op
            self.snap_to_hands()
        self._announce("operator", cause)
        return True

    def hand_back(self) -> bool:
        """The policy taken over drives again: it predicts a fresh chunk from the current
        observation at the next action (its episode clock ran on meanwhile). False when
        there is none."""
        with self.lock:
            op = self.held_policy
            if op is None:
                return False
            op.policy.reset()  # no stale chunk from before the takeover
            op.resume()
            with self._policy_lock:
                self.held_policy = None
                self.policy = op
        self._announce("policy", "hand back")
        return True

    @property
    def control_owner(self) -> str:
        """Who drives the robot: "policy", "script" or "operator"."""
        return "policy" if self.policy is not None else ("script" if self.script is not None else "operator")

    def _announce(self, owner: str, cause: str) -> None:
        for cb in self.on_control:
            cb(owner, cause)

    # -- script mode ------------------------------------------------------------------------
    def start_script(self, kind: str = "multi") -> str:
        """Let the task's scripted expert of `kind` drive the robot from where it is (the
        gizmos stop commanding; `stop_script` hands back). Its perception noise is drawn
        from the scene's seed, as `hmc demos` draws it."""
        from hmc_app.demos import make_expert

        expert = make_expert(self.task_name, kind, seed=self.seed)
        self.stop_policy(snap=False)
        with self._policy_lock:
            self.script = expert
            self._script_started = False
            self._script_ticks = 0
            self._script_logged = 0
            self._script_gave_up = False
        self._announce("script", "script started")
        return f"{type(expert).__name__} ({kind})"

    def stop_script(self, *, snap: bool = True) -> None:
        """Back to the gizmos, from where the robot is now."""
        with self.lock:
            with self._policy_lock:
                was = self.script
                self.script = None
            if was is not None and snap:
                self.snap_to_hands()
        if was is not None:
            self._announce("operator", "script stopped")

    @property
    def phase(self) -> tuple[PhaseChange, bool] | None:
        """In script mode once it runs: the latest phase change (phase, expert, cause, time)
        and whether the script has played its last step; None otherwise."""
        script = self.script
        if script is None or not script.transitions:
            return None
        return script.transitions[-1], script.finished

    def _script_tick(self, script: ScriptedExpert) -> None:
        if not self._script_started:  # planned on the loop thread, from this tick's state
            script.reset(self.session)
            self._script_started = True
        if self._script_ticks % COMMAND_EVERY == 0:
            cmd = script.act(self.session)
            self.last_command = cmd
            self.session.command(cmd)
            self.command_rate.tick()
            for change in script.transitions[self._script_logged :]:
                for cb in self.on_phase:
                    cb(change)
            self._script_logged = len(script.transitions)
            if script.gave_up is not None and not self._script_gave_up:
                self._script_gave_up = True
                for cb in self.on_give_up:
                    cb(script.phase, script.gave_up)
        self._script_ticks += 1

    def operator_tick(self, dt: float = 1.0 / OPERATOR_RATE) -> OperatorCommand | None:
        """One 50 Hz operator tick: IK, blend, one `OperatorCommand` sent to the session
        (in policy or script mode nothing: they command from the loop thread, `_policy_tick`)."""
        self._paused = False
        if self.policy is not None or self.script is not None:
            return self.last_command
        if self._needs_snap:  # after a refused policy action: from where the robot is
            self._needs_snap = False
            self.snap_to_hands()
        with self.lock:
            snap = self.runner.snapshot()
            op = self.operator
            p_local, r_local = self.pelvis_frame_targets(snap)
            r_wp, x_wp = snap.pelvis_rot, snap.pelvis_pos
            for name, _, pos, rot in self._obstacles:
                self.ik.set_obstacle_pose(name, r_wp.T @ (pos - x_wp), r_wp.T @ rot)
            wb = op.whole_body()
            t0 = time.perf_counter()
            q_d = self.ik.solve(p_local, r_local, waist=waist_joint_targets(wb))
            self.ik_seconds = time.perf_counter() - t0
            self.ik_time.tick()
            self.latency.ik_done()
            weights = op.advance(dt)
            profiles = op.profiles()
            q_cmd = q_d
            if weights[0] > 1e-4:
                self._gravity_model.update(q_d, np.zeros_like(q_d), snap.body_quat[self._pelvis_body])
                q_cmd = sag_precompensated(
                    q_d,
                    self._gravity_model.gravity_torques(),
                    weights[0],
                    weights[1],
                    profiles.position.kp,
                    profiles.joint_impedance.stiffness,
                )
            targets = ControlTargets(q_cmd, np.zeros_like(q_d), p_local, r_local)
            cmd = OperatorCommand(targets, profiles, weights, wb, op.modality)
            if self._stale():
                return None
            self.session.command(cmd)
            self.latency.commanded(cmd)
            self.last_command = cmd
            self.command_rate.tick()
            return cmd

    def _stale(self) -> bool:
        """True (and the targets snapped to the hands) when the watchdog damped the arms
        while this command was being made, from targets older than the damping: this thread
        stalled past the watchdog's timeout (a blocked solve, a starved process). The robot
        sagged meanwhile; sending old targets would jerk it back, so the next tick asks for
        where the hands are now."""
        last = self.session.last
        damping = last is not None and last.mode == "damping: watchdog"
        if not damping:
            self._snapped_in_damping = False
            return False
        if self._snapped_in_damping:
            return False
        self.snap_to_hands()
        return True

    def page_tick(self, drive: bool, dt: float = 1.0 / OPERATOR_RATE) -> OperatorCommand | None:
        """The page's operator tick: an `operator_tick` while `drive` (a tab in control and
        answering, `ControlLink`), nothing otherwise (the controller's watchdog then damps
        the arms). The first tick after a pause snaps the targets to the hands first
        (`snap_to_hands`), so control resumes from the current state without a jump."""
        if not drive:
            self._paused = True
            return None
        if self._paused:
            self.snap_to_hands()
            self._paused = False
        return self.operator_tick(dt)

    def _policy_tick(self) -> None:
        """Before each loop tick: the policy's action when one is due (on the loop thread).
        The first waits for a tick that carries a head-camera frame (the camera renders on
        ticks that are multiples of its period, which the actions then share), so, as in a
        rollout, every chunk is predicted from a frame of its own tick; none while the page
        does not drive."""
        with self._policy_lock:
            if self.script is not None and not self._paused:
                self._script_tick(self.script)
                return
            op = self.policy
            if op is None or self._paused:
                return
            rec = self.session.last
            if rec is None or not op.has_image or not op.due(rec):
                return
            if op.actions == 0 and rec.state.rgb is None:
                return
            try:
                cmd = op.act(rec)
            except HmcError as exc:  # a policy whose action is refused (NaN, overflow) stops, not the loop
                self.policy = None
                self._refused = (op, str(exc))
            else:
                self.last_command = cmd
                self.session.command(cmd)
                self.command_rate.tick()
        if self._refused is not None:
            self._after_refusal()

    def _after_refusal(self) -> None:
        """After a refused policy action (on the loop thread, outside the policy lock): the
        policy is closed and the operator holds the robot where it is."""
        refused = self._refused
        if refused is None:
            return
        op, reason = refused
        self._refused = None
        op.close()
        self._restore_page_estimate()
        self.session.command(self.session.hold_command())  # nothing of the refused action reaches a motor
        self.last_error = f"policy stopped: its action was refused ({reason})"
        self._needs_snap = True
        self._announce("operator", "policy action refused")

    @property
    def paused(self) -> bool:
        """True while the page sends no commands (no tab in control and answering)."""
        return self._paused

    # -- headless lockstep ---------------------------------------------------------------------
    def advance(self, seconds: float, drive: Callable[[float], bool] | None = None) -> None:
        """Run `seconds` of simulated time on this thread with an operator tick every 20 ms
        (deterministic; for tests and scripts, not while the background loop runs).
        `drive`: None, an `operator_tick` every 20 ms; else a function of the simulated time
        [s] deciding each tick, as the page's loop does (`page_tick`)."""
        every = int(round(1.0 / (OPERATOR_RATE * self.sim.control_dt)))
        self.runner.hook_every = every

        def hook(tick: int) -> None:
            if drive is None:
                self.operator_tick()
            else:
                self.page_tick(drive(self.sim.time))

        self.runner.hooks.append(hook)
        try:
            self.runner.advance(seconds)
        finally:
            self.runner.hooks.remove(hook)

    @property
    def expert_names(self) -> tuple[str, ...]:
        return EXPERTS
