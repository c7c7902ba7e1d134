"""Headless teleop: the engine the page drives, without a browser."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pytest

from hmc_app.control import EXPERTS
from hmc_app.errors import ConfigError
from hmc_app.session import OperatorCommand
from hmc_app.teleop.engine import TeleopEngine
from hmc_app.teleop.operator_state import OperatorState

if TYPE_CHECKING:
    from hmc_app.policy.rollout import PolicyOperator


@pytest.fixture
def random_checkpoint(tmp_path):
    """A tiny policy checkpoint with random weights (policy mode's plumbing needs no skill)."""
    import torch

    from hmc_app.policy.bench import _config
    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.hmc_policy import HMCPolicy

    torch.manual_seed(0)
    return str(
        save_checkpoint(tmp_path / "policy", HMCPolicy(_config("tiny", 32, 4)), meta={"stage": "test", "step": 0})
    )


RATE_LIMIT_PER_TICK = 2.0  # [N m] per 2 ms tick (1000 N m/s)
REACH = np.array([0.06, 0.0, 0.08])  # a 10 cm move, forward and up


def _tick(engine: TeleopEngine) -> OperatorCommand:
    """One operator tick's command (outside policy mode there always is one)."""
    cmd = engine.operator_tick()
    assert cmd is not None
    return cmd


def _policy(engine: TeleopEngine) -> PolicyOperator:
    """The operator of the policy that drives (policy mode is on)."""
    assert engine.policy is not None
    return engine.policy


def _engine(mode: str) -> TeleopEngine:
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.operator.set_transition_time(0.0)
    engine.operator.set_mode(mode)
    engine.advance(0.3)
    return engine


@pytest.mark.parametrize("mode", EXPERTS)
def test_palm_reaches_a_gizmo_target_10_cm_away_within_2_cm_in_2_s(mode):
    engine = _engine(mode)
    start = engine.snapshot().palm_pos.copy()
    target = start[0] + REACH
    assert np.linalg.norm(REACH) == pytest.approx(0.1)
    engine.set_hand_target(0, target)
    engine.advance(2.0)
    palm = engine.snapshot().palm_pos
    assert np.linalg.norm(palm[0] - target) < 0.02
    assert np.linalg.norm(palm[1] - start[1]) < 0.02  # the other hand stays
    assert engine.session.controller.status.mode == "active"


def test_switching_modes_mid_motion_has_no_torque_step_over_the_rate_limit():
    engine = _engine("position")
    engine.operator.set_transition_time(0.3)
    taus: list[np.ndarray] = []
    engine.session.listeners.append(lambda rec: taus.append(rec.motor.tau_ff.copy()))
    target = engine.snapshot().palm_pos[0] + REACH
    engine.set_hand_target(0, target)
    for mode in ("cartesian_impedance", "joint_impedance", "hybrid", "position"):
        engine.advance(0.25)  # the hand is still moving when the mode changes
        engine.operator.set_mode(mode)
    engine.advance(1.0)
    steps = np.abs(np.diff(np.array(taus), axis=0))
    assert steps.max() <= RATE_LIMIT_PER_TICK + 1e-9
    assert np.linalg.norm(engine.snapshot().palm_pos[0] - target) < 0.02


def test_mode_button_moves_the_weights_smoothly_over_the_transition_time():
    op = OperatorState()
    op.set_transition_time(1.0)
    op.set_mode("cartesian_impedance")
    seen = [op.advance(0.02) for _ in range(60)]
    steps = np.abs(np.diff(np.array(seen), axis=0)).max()
    assert steps < 0.04  # smoothstep over 50 ticks: at most 1.5/50 per tick
    np.testing.assert_allclose(seen[-1], [0, 0, 1, 0])
    assert op.modality == EXPERTS.index("cartesian_impedance")


def test_direct_weights_are_normalised_onto_the_simplex():
    op = OperatorState()
    op.set_direct_weights([1.0, 1.0, 2.0, 0.0])
    np.testing.assert_allclose(op.advance(0.02), [0.25, 0.25, 0.5, 0.0])
    with pytest.raises(ConfigError):
        op.set_direct_weights([0, 0, 0, 0])


def test_stiffness_sliders_reach_the_profiles():
    op = OperatorState()
    op.set_cartesian_gains(1, stiffness=800.0, damping=40.0)
    op.set_joint_gains(0, stiffness_scale=2.0)
    op.set_force(1, 10.0, "-z")
    prof = op.profiles()
    np.testing.assert_allclose(prof.cartesian_impedance.stiffness[1, :3], 800.0)
    np.testing.assert_allclose(prof.hybrid.damping[1, :3], 40.0)
    assert prof.joint_impedance.stiffness[3] == pytest.approx(2 * 20.0)
    assert prof.hybrid.force[1, 2] == 10.0 and prof.hybrid.task_frame[1][:, 2] @ [0, 0, -1] == pytest.approx(1.0)
    with pytest.raises(ConfigError):
        op.set_cartesian_gains(0, stiffness=-1.0)


def test_without_commands_the_watchdog_damps_and_a_snap_resumes_without_a_jump():
    engine = _engine("cartesian_impedance")
    engine.runner.advance(1.0)  # no operator ticks: the page stopped sending
    assert engine.session.controller.status.mode == "damping: watchdog"
    engine.snap_to_hands()  # what a reconnecting page does
    palm_before = engine.snapshot().palm_pos.copy()
    p_local, _ = engine.pelvis_frame_targets()
    cmd = _tick(engine)
    np.testing.assert_allclose(cmd.targets.palm_position, p_local)
    taus = []
    engine.session.listeners.append(lambda rec: taus.append(rec.motor.tau_ff.copy()))
    engine.advance(0.5)
    assert engine.session.controller.status.mode == "active"
    assert np.abs(np.diff(np.array(taus), axis=0)).max() <= RATE_LIMIT_PER_TICK + 1e-9
    assert np.linalg.norm(engine.snapshot().palm_pos - palm_before, axis=1).max() < 0.03


def test_a_snap_keeps_a_tracked_waist_command_and_resets_a_far_one():
    """A stall/resume of a slow page snaps the targets to the robot: the whole-body command
    stays as it was while the waist tracks it, and goes to the measured waist when not."""
    engine = _engine("position")
    before = _tick(engine).whole_body
    engine.snap_to_hands()
    assert _tick(engine).whole_body == before  # no churn
    engine.operator.set_whole_body(waist_rpy=(0.0, 0.0, 0.3))  # a command the waist has not followed yet
    engine.snap_to_hands()
    assert engine.session.last is not None
    yaw, roll, pitch = engine.session.last.state.q[:3]
    after = _tick(engine).whole_body
    assert (after.waist_roll, after.waist_pitch, after.waist_yaw) == pytest.approx((roll, pitch, yaw))
    assert abs(after.waist_yaw - 0.3) > 0.2


def test_rebuild_switches_the_task_and_keeps_operator_settings():
    engine = _engine("hybrid")
    engine.operator.set_cartesian_gains(0, stiffness=500.0)
    engine.rebuild("wipe_table", "unseen", 3)
    assert engine.sim.task.name == "wipe_table" and engine.seed == 3
    assert engine.operator.cartesian_stiffness[0] == 500.0
    assert engine.operator.mode == "hybrid"
    engine.advance(0.1)


def test_policy_mode_drives_the_robot_and_hands_back_to_the_gizmos(random_checkpoint):
    """A checkpoint (random weights are enough here) takes over the session's commands at
    its own rate with the head camera rendered for it; stopping returns to the gizmos."""
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    assert "policy" in engine.start_policy(random_checkpoint)
    engine.advance(0.5)
    rec = engine.session.last
    assert rec is not None and rec.command is not None and engine.policy is not None
    assert rec.command is engine.last_command and rec.mode == "active"
    assert engine.session.camera_every == engine.policy.ticks_per_action
    assert engine.policy._image.std() > 0  # the policy saw the head camera
    # 25 Hz in simulated time (paced by the simulation's ticks, not the operator thread's)
    assert abs(engine.policy.actions - 0.5 / (engine.policy.ticks_per_action * engine.sim.control_dt)) <= 1
    assert set(engine.policy.image_ages) == {0}  # every chunk from a frame of its own tick, as in a rollout
    np.testing.assert_allclose(rec.command.weights.sum(), 1.0)
    engine.stop_policy()
    assert engine.policy is None and engine.session.camera_every == 0
    engine.advance(0.1)
    assert engine.session.last is not None and engine.last_command is not None
    assert (
        engine.session.last.command is engine.last_command and engine.last_command.modality == engine.operator.modality
    )


def test_policy_mode_reads_palm_wrenches_as_the_policy_was_trained_to(random_checkpoint):
    """The page's controller solves the palm wrenches jointly; a policy trained on the
    arm-only solve gets that solve while it drives (the tick's wrenches are the arm solve's
    of the same residual), the page's own comes back when it stops, and during a recording
    (whose metadata names one solve) such a policy is refused."""
    from hmc_app.control.force_estimator import OBSERVER_GAIN, palm_wrenches

    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    controller = engine.session.controller
    assert controller.config.palm_wrench_solve == "joint"
    with pytest.raises(ConfigError, match="stop the recording"):
        engine.start_policy(random_checkpoint, recording=True)
    assert engine.policy is None and controller.config.palm_wrench_solve == "joint"
    engine.start_policy(random_checkpoint)  # trained on "arm" wrenches
    assert engine.policy is not None
    assert controller.config.palm_wrench_solve == "arm"
    assert controller.observer.gain == engine.policy.policy.config.observer_gain == controller.config.observer_gain
    engine.advance(0.2)
    arm = palm_wrenches(controller.observer.residual, controller.hands)
    np.testing.assert_allclose(controller.palm_wrench, arm, atol=1e-9)
    engine.stop_policy()
    assert controller.config.palm_wrench_solve == "joint" and controller.observer.gain == OBSERVER_GAIN
    engine.advance(0.2)
    arm = palm_wrenches(controller.observer.residual, controller.hands)
    assert np.abs(controller.palm_wrench - arm).max() > 1e-6  # the joint solve again


def test_policy_mode_can_ensemble_chunks_and_refuses_a_bad_coefficient(random_checkpoint):
    """With temporal ensembling the page's policy predicts a chunk at every action, each
    from a frame of its own, and the played action averages overlapping predictions."""
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    with pytest.raises(ConfigError, match="--ensemble"):
        engine.start_policy(random_checkpoint, ensemble=-1.0)
    assert engine.policy is None  # nothing changed
    assert "ensembling" in engine.start_policy(random_checkpoint, ensemble=0.01)
    engine.advance(0.5)
    op = _policy(engine)
    assert op.ensemble == 0.01 and op.actions >= 10
    assert len(op.image_ages) == op.actions  # a prediction at every action
    assert set(op.image_ages) == {0}  # each from a frame of its own tick
    assert len(op.policy._chunks) > 1  # overlapping chunks are averaged
    assert engine.session.last is not None and engine.session.last.command is not None
    np.testing.assert_allclose(engine.session.last.command.weights.sum(), 1.0, atol=1e-6)
    engine.stop_policy()


def test_the_simulation_thread_closes_the_head_camera_renderer_it_rendered_with():
    """The renderer's OpenGL context is current on the thread that rendered; closing it
    from another (the garbage collector after a scene reset) fails with EGL_BAD_ACCESS."""
    import threading
    import time

    engine = TeleopEngine("lift_bottle", realtime=False)
    threads = set()
    engine.session.listeners.append(lambda rec: rec.state.rgb is not None and threads.add(threading.get_ident()))
    engine.session.request_camera("test", 10)
    engine.runner.start()
    end = time.monotonic() + 30
    while not threads and time.monotonic() < end:
        time.sleep(0.01)
    engine.runner.stop()
    assert threads and threading.get_ident() not in threads  # the frames came from the loop's thread
    assert engine.session.robot._renderer is None  # which closed its renderer when it ended
    engine.advance(0.02)  # rendering again on this thread opens a new one
    assert engine.session.robot._renderer is not None


def test_policy_mode_keeps_its_rate_in_simulated_time_however_late_the_operator_thread_runs(random_checkpoint):
    """The simulation loop runs on its own thread, flat out, while this (operator) thread
    ticks only every 50 ms of wall time: the policy still acts 25 times per simulated
    second, each time from a frame of its own tick, as `hmc rollout` plays it."""
    import time

    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    engine.start_policy(random_checkpoint)
    op = _policy(engine)
    t0 = engine.sim.time
    engine.runner.start()
    try:
        end = time.monotonic() + 120
        while engine.sim.time < t0 + 1.0 and time.monotonic() < end:
            engine.page_tick(True)
            time.sleep(0.05)
    finally:
        engine.runner.stop()
    elapsed = engine.sim.time - t0
    assert elapsed >= 1.0
    expected = elapsed / (op.ticks_per_action * engine.sim.control_dt)
    assert abs(op.actions - expected) <= 2, (op.actions, expected)
    assert set(op.image_ages) == {0}


def test_a_stalled_page_stops_the_policy_too_and_it_resumes_when_the_page_answers(random_checkpoint):
    """Policy mode acts on the simulation thread, but only while the page drives: a tab that
    stops answering stops the policy's commands, and the watchdog damps the arms."""
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    engine.start_policy(random_checkpoint)
    op = _policy(engine)
    t0 = engine.sim.time
    engine.advance(1.0, drive=lambda t: t < t0 + 0.2)  # the tab stalls after 0.2 s
    assert 3 <= op.actions <= 6  # 25 Hz for 0.2 s, then none
    assert engine.session.controller.status.mode == "damping: watchdog"
    stalled = op.actions
    engine.advance(0.4, drive=lambda t: True)  # it answers again
    assert op.actions >= stalled + 8
    assert engine.session.controller.status.mode == "active"


def test_recording_from_the_page_writes_an_episode_with_camera_and_hashes(tmp_path):
    from hmc_app.record import read_episode
    from hmc_app.teleop.recording import RECORD_CAMERA_EVERY, RecordingControl

    engine = TeleopEngine("lift_bottle", realtime=False)
    rc = RecordingControl(engine, folder=tmp_path)
    assert rc.path_for("/etc/passwd").parent == tmp_path.resolve()  # names cannot leave the folder
    path = rc.start("../demo one")
    assert path.parent == tmp_path.resolve() and engine.session.camera_every == RECORD_CAMERA_EVERY
    engine.advance(0.5)
    rc.mark(True)
    saved = rc.stop()
    assert engine.session.camera_every == 0
    assert saved is not None
    ep = read_episode(saved)
    assert ep.result is not None
    assert ep.meta["source"] == "teleop" and ep.meta["robot_sha256"] and ep.result["success"] is True
    assert len(ep.images) == pytest.approx(0.5 / (RECORD_CAMERA_EVERY * engine.sim.control_dt), abs=1)


def test_stopping_the_policy_during_a_recording_keeps_the_recordings_camera_frames(tmp_path, random_checkpoint):
    """Camera-rate requests per owner: policy mode and the recording each ask for head-camera
    images; stopping the policy withdraws only its own request."""
    from hmc_app.record import read_episode
    from hmc_app.teleop.recording import RECORD_CAMERA_EVERY, RecordingControl

    engine = TeleopEngine("lift_bottle", realtime=False)
    rc = RecordingControl(engine, folder=tmp_path)
    rc.start("with_policy")
    engine.start_policy(random_checkpoint)
    both = min(RECORD_CAMERA_EVERY, _policy(engine).ticks_per_action)
    assert engine.session.camera_every == both  # the fastest request
    engine.advance(0.4)
    engine.stop_policy()
    assert engine.session.camera_every == RECORD_CAMERA_EVERY  # the recording still wants images
    engine.advance(0.6)
    saved = rc.stop()
    assert engine.session.camera_every == 0 and engine.session.camera_requests == {}
    assert saved is not None
    ep = read_episode(saved)
    expected = 0.4 / (both * engine.sim.control_dt) + 0.6 / (RECORD_CAMERA_EVERY * engine.sim.control_dt)
    assert len(ep.images) == pytest.approx(expected, abs=2)
    gaps = np.diff(ep.images.times)  # frames all through, after the policy stopped too
    assert ep.images.times[-1] > 0.9 and gaps.max() <= RECORD_CAMERA_EVERY * engine.sim.control_dt + 0.01


# -- stalled pages (heartbeat) -------------------------------------------------------------------


def test_control_link_drives_only_while_the_controlling_tab_answers():
    from hmc_app.teleop.heartbeat import ControlLink

    link = ControlLink(stale_after=1.0, clock=lambda: 0.0)
    assert not link.driving(0.0) and link.status(0.0).text() == "no tab connected"
    link.connect(1, now=0.0)
    assert link.controller == 1 and not link.driving(0.5)  # loaded, but not answered yet
    link.answered(1, rtt=0.03, now=0.6)
    assert link.driving(0.6) and link.driving(1.6)
    assert not link.driving(1.61)  # silent for more than 1 s: stalled
    st = link.status(2.0)
    assert st.controller == 1 and st.silent_for == pytest.approx(1.4) and "has not answered" in (st.warning(1.0) or "")
    link.answered(1, rtt=0.03, now=2.1)
    assert link.driving(2.1)  # answers again: drives again

    # a second tab: it does not take control by connecting while the first one answers ...
    link.connect(2, now=2.2)
    link.answered(2, now=2.2)
    assert link.controller == 1
    # ... but by an input; then the first tab's silence no longer matters, the second's does
    link.input(2)
    link.input(None)  # a value the server set itself: nobody's input
    assert link.controller == 2 and link.driving(3.0)
    assert not link.driving(3.3)
    # the stalled controller's tab closes: nobody is in control until a tab sends an input
    link.answered(1, now=3.3)
    link.disconnect(2)
    assert link.controller is None and not link.driving(3.3)
    assert "no tab in control" in (link.status(3.3).warning(1.0) or "")
    link.input(1)
    assert link.controller == 1 and link.driving(3.4)
    # a tab that connects while the controlling one is silent takes control
    link.connect(3, now=5.0)
    assert link.controller == 3 and not link.driving(5.0)  # until its first answer
    link.answered(3, now=5.5)
    assert link.driving(5.5)


def test_a_stalled_page_stops_the_commands_the_watchdog_damps_and_its_answer_resumes_without_a_jump():
    """The page's operator loop in lockstep with the simulation (simulated time as the
    heartbeat clock): the controlling tab answers at 5 Hz, goes silent, answers again."""
    from hmc_app.teleop.heartbeat import HEARTBEAT_PERIOD, ControlLink

    engine = _engine("cartesian_impedance")
    link = ControlLink(stale_after=1.0, clock=lambda: engine.sim.time)
    link.connect(7)
    silent: list[float | None] = [None, None]  # [from, until) simulated time without answers
    last = [-1.0]

    def drive(t: float) -> bool:
        start, until = silent
        quiet = start is not None and until is not None and start <= t < until
        if not quiet and t - last[0] >= HEARTBEAT_PERIOD - 1e-9:
            link.answered(7, rtt=0.02)
            last[0] = t
        return link.driving()

    log = []  # (time, mode, tau_ff) every control tick
    engine.session.listeners.append(lambda rec: log.append((rec.state.time, rec.mode, rec.motor.tau_ff.copy())))
    engine.advance(0.5, drive)
    assert engine.session.controller.status.mode == "active" and not engine.paused
    target = engine.snapshot().palm_pos[0] + np.array([0.05, 0.0, 0.0])
    engine.set_hand_target(0, target)  # the hand is on its way (pushing) when the page stalls
    engine.advance(0.3, drive)
    t_stall = engine.sim.time
    silent[:] = [t_stall, t_stall + 3.0]
    engine.advance(3.0, drive)
    modes = [(t, m) for t, m, _ in log if t >= t_stall]
    damped = next(t for t, m in modes if m == "damping: watchdog")
    # the last answer came at most one period before the stall; 1 s later commands stop,
    # 0.5 s after the last command the watchdog damps
    assert 1.0 + 0.5 - HEARTBEAT_PERIOD - 0.05 <= damped - t_stall <= 1.0 + 0.5 + 0.05
    assert all(m == "damping: watchdog" for t, m in modes if t > damped)
    assert engine.paused and "has not answered" in (link.status().warning(1.0) or "")
    # the page answers again: the next operator tick snaps to the hands and drives
    palm_back = engine.snapshot().palm_pos.copy()
    n = len(log)
    engine.advance(0.06, drive)
    assert not engine.paused and engine.session.controller.status.mode == "active"
    p_local, _ = engine.pelvis_frame_targets()
    assert engine.last_command is not None
    np.testing.assert_allclose(engine.last_command.targets.palm_position, p_local, atol=1e-3)
    np.testing.assert_allclose(
        engine.operator.hand_targets()[0], palm_back, atol=0.01
    )  # the targets are where the hands were
    engine.advance(1.0, drive)
    assert engine.session.controller.status.mode == "active"
    taus = np.array([tau for _, _, tau in log])
    assert np.abs(np.diff(taus, axis=0)).max() <= RATE_LIMIT_PER_TICK + 1e-9  # no torque jump, at any point
    assert np.linalg.norm(engine.snapshot().palm_pos - palm_back, axis=1).max() < 0.03  # no jump back to the old target
    assert n < len(log)


def _app():
    from hmc_app.teleop.address import free_port
    from hmc_app.teleop.app import TeleopApp

    return TeleopApp("lift_bottle", port=free_port())


class _TabEvent:
    """What viser passes to a callback for a tab's input (client_id set)."""

    def __init__(self, target, client_id: int) -> None:
        self.target, self.client_id, self.client = target, client_id, None


def test_dashboard_sliders_follow_the_blend_and_the_waist_without_feeding_back():
    import viser.transforms as vtf

    from hmc_app.teleop.gizmos import rotation_from_waist_rpy

    app = _app()
    try:
        d, op = app.dashboard, app.engine.operator
        op.set_transition_time(1.0)
        op.set_mode("position")  # what a mode button does
        seen = []
        for _ in range(50):
            op.advance(0.02)
            d.follow()
            seen.append([s.value for s in d.weight_sliders])
        seen = np.array(seen)
        assert 0.2 < seen[20, 0] < 0.8  # mid-transition: the sliders move with the weights
        np.testing.assert_allclose(seen[-1], [1.0, 0.0, 0.0, 0.0])
        np.testing.assert_allclose(seen, np.round(np.array(seen), 2))
        assert not op.direct and op.mode == "position"  # following did not become direct-weights input

        # the head gizmo turns the waist: the waist sliders follow, the command stays exact
        app.engine.advance(0.05)
        snap = app.engine.snapshot()
        app.gizmos.head.wxyz = vtf.SO3.from_matrix(snap.pelvis_rot @ rotation_from_waist_rpy((0.1, -0.2, 0.6))).wxyz
        app.gizmos._on_head(client_id=None)  # what the head gizmo's on_update does
        np.testing.assert_allclose(op.waist_rpy, (0.1, -0.2, 0.6), atol=1e-6)
        np.testing.assert_allclose([s.value for s in d.waist], (0.1, -0.2, 0.6))
        version = op.version
        d.follow()
        assert op.version == version  # nothing fed back into the operator state

        # a tab moves one waist slider: only that angle changes, and that tab takes control
        app.link.connect(5)
        d.waist[2]._impl.value = 0.3
        for cb in d.waist[2]._impl.update_cb:
            cb(cast(Any, _TabEvent(d.waist[2], 5)))  # a stand-in for viser's GuiEvent
        np.testing.assert_allclose(op.waist_rpy, (0.1, -0.2, 0.3), atol=1e-6)
        assert app.link.controller == 5
        d.follow()  # right after, the slider the tab moved is left alone
        assert d.waist[2].value == 0.3
    finally:
        app.server.stop()


def test_the_force_label_says_when_the_estimate_is_unreliable_and_not_in_the_default_posture():
    from hmc_app.control.force_estimator import WELL_CONDITIONED

    app = _app()
    try:
        app.engine.advance(0.2)
        app.render_once(status=False, plots=False)
        conditioning = app.engine.session.controller.palm_wrench_conditioning()
        assert (conditioning > WELL_CONDITIONED).all()  # the page's starting posture is well conditioned
        assert not any("unreliable" in label.text for label in app.scene_view.labels)
        snap = app.engine.snapshot()
        forces = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 12.0]])
        app.scene_view.update_forces(snap, forces, forces, np.array([0.1, 0.002]))
        left, right = (label.text for label in app.scene_view.labels)
        assert left == "5.0 N" and "unreliable" in right and "0.002" in right
        app.scene_view.update_forces(snap, forces, forces, np.array([0.1, 0.1]), np.array([False, True]))
        left, right = (label.text for label in app.scene_view.labels)
        assert left == "5.0 N" and "unreliable" in right and "touches the body" in right
        last = app.engine.session.last
        assert last is not None and not app.engine.self_contact.touching(last.state.q).any()
    finally:
        app.server.stop()


def test_the_page_shows_every_body_where_the_simulator_has_it_while_an_arm_reaches():
    """The scene sends a body only when it moved past the deadband: after every frame, each
    moving body's frame on the page is within the deadband of the simulator's pose, while
    the right hand reaches 10 cm and once it has settled."""
    from hmc_app.teleop.scene_view import POSE_DEADBAND
    from hmc_app.vocabulary import PALM_SITES

    app = _app()
    try:
        e, view = app.engine, app.scene_view
        e.advance(0.2)
        app.render_once(status=False, plots=False)
        palm_body = int(e.sim.model.site_bodyid[e.sim.model.site(PALM_SITES[1]).id])
        start = np.array(view.frames[palm_body].position)
        e.set_hand_target(1, e.snapshot().palm_pos[1] + REACH)
        worst = 0.0
        for _ in range(60):  # 1.5 s of frames at 40 Hz
            e.advance(0.025)
            app.render_once(status=False, plots=False)
            snap = e.snapshot()
            for b in view.dynamic:
                f = view.frames[b]
                worst = max(worst, float(np.abs(np.array(f.position) - snap.body_pos[b]).max()))
                q, q_sim = np.array(f.wxyz), snap.body_quat[b]
                assert min(np.abs(q - q_sim).max(), np.abs(q + q_sim).max()) <= POSE_DEADBAND + 1e-12, b
        assert worst <= POSE_DEADBAND + 1e-12
        assert np.linalg.norm(np.array(view.frames[palm_body].position) - start) > 0.07  # the page followed the reach
    finally:
        app.server.stop()


def test_a_rate_meter_reads_zero_once_its_events_stop():
    """The status line's rates (IK, commands, render): a meter whose events stopped (the IK
    while a policy drives) reads 0 after its window, not its last rate."""
    from hmc_app.teleop.runner import RateMeter

    meter = RateMeter(window=1.0)
    for k in range(26):
        meter.tick(now=10.0 + 0.02 * k)  # 50 Hz for 0.5 s
    assert meter.rate_at(10.5) == pytest.approx(50.0)
    assert meter.rate_at(11.2) == pytest.approx(50.0)  # the events of the last second: 10.2 .. 10.5
    assert meter.rate_at(11.6) == 0.0


def test_script_mode_plays_the_scripted_expert_on_the_page_and_records_its_phases(tmp_path):
    """The page's Script tab: the task's multi-expert script lifts the bottle from the page's
    session as `hmc demos` does, the status names its phase, and a recording made meanwhile
    carries a phase event for every phase change."""
    from hmc_app.record import read_episode
    from hmc_app.teleop.recording import RecordingControl

    engine = TeleopEngine("lift_bottle", realtime=False)
    rc = RecordingControl(engine, folder=tmp_path)
    engine.on_phase.append(rc.phase_event)
    rc.start("scripted")
    before = engine.phase
    assert before is None
    assert "multi" in engine.start_script("multi")
    engine.advance(6.0)
    assert engine.phase is not None and engine.script is not None
    change, finished = engine.phase
    assert [c.phase for c in engine.script.transitions] == ["reach", "squeeze", "lift", "hold"]
    assert change.phase == "hold" and change.cause.startswith("moved") and not finished
    status = engine.sim.task_status()
    assert status.stages["lifted"], status  # ground truth: the bottle is up
    last = engine.session.last
    assert last is not None and last.command is engine.last_command
    saved = rc.stop()
    assert saved is not None
    events = [e for e in read_episode(saved).events if e.kind == "phase"]
    assert [e.data["phase"] for e in events] == ["reach", "squeeze", "lift", "hold"]
    assert events[0].data["expert"] == "position"
    engine.stop_script()
    after = (engine.script, engine.phase)
    assert after == (None, None)
    engine.advance(0.1)
    assert engine.last_command is not None
    assert engine.last_command.modality == engine.operator.modality  # the gizmos command again


def test_taking_over_from_a_policy_and_handing_back_is_recorded_without_a_jump(tmp_path, random_checkpoint):
    """While a policy drives, the operator takes over (the targets snap to the hands: the
    first operator command asks for where the palms are), drives, and hands back; the
    policy acts again with its clock running on. A recording started before says who was
    in control at every moment: its `control` events."""
    from hmc_app.record import read_episode
    from hmc_app.teleop.recording import RecordingControl

    engine = TeleopEngine("lift_bottle", realtime=False)
    rc = RecordingControl(engine, folder=tmp_path)
    engine.on_control.append(rc.control_event)
    rc.start("takeover")
    engine.start_policy(random_checkpoint)
    engine.advance(0.4)
    op = engine.policy
    assert op is not None and engine.control_owner == "policy"
    assert engine.take_over("test") and engine.policy is None and engine.held_policy is op
    palms = engine.snapshot()  # where the palms were at the takeover
    engine.advance(0.02)  # one operator tick
    last = engine.session.last
    assert last is not None and last.command is not None
    cmd = last.command
    r, x = palms.pelvis_rot, palms.pelvis_pos
    measured = (palms.palm_pos - x) @ r  # the palms in the pelvis frame, where the command asks
    assert np.linalg.norm(cmd.targets.palm_position - measured, axis=1).max() < 0.005
    assert cmd is engine.last_command and engine.control_owner == "operator"
    pos, rot = engine.operator.hand_targets()
    engine.set_hand_target(1, pos[1] + np.array([0.0, 0.0, 0.03]), rot[1])
    engine.advance(0.3)
    actions = op.actions
    start = op.start_time
    assert engine.hand_back() and engine.policy is op and engine.control_owner == "policy"
    engine.advance(0.3)
    assert op.actions > actions and op.start_time == start  # acting again, on the same clock
    engine.stop_policy()
    saved = rc.stop()
    assert saved is not None
    events = [
        (e.kind, e.data.get("owner"), e.data.get("cause")) for e in read_episode(saved).events if e.kind == "control"
    ]
    assert events == [
        ("control", "operator", "recording started"),
        ("control", "policy", "policy started"),
        ("control", "operator", "test"),
        ("control", "policy", "hand back"),
        ("control", "operator", "policy stopped"),
    ]
    # The correction data: only the operator's driving from the takeover to the hand back.
    from hmc_app.dataset import build_dataset
    from hmc_app.dataset.dataset import load_dataset

    ep = read_episode(saved)
    control = [e for e in ep.events if e.kind == "control"]
    took, back = control[2].time, control[3].time
    ds = load_dataset(build_dataset([saved], tmp_path / "corrections", interventions_only=True))
    (entry,) = ds.meta["episodes"]
    assert entry["intervention"] == 0 and ds.meta["interventions_only"]
    t = np.asarray(ds.arrays["time"])
    assert len(t) == entry["length"] >= 5  # 0.32 s at 25 Hz
    assert t.min() >= took - 1e-9 and t.max() < back
    everything = load_dataset(build_dataset([saved], tmp_path / "all"))
    assert len(everything.arrays["time"]) > len(t) + 10  # the policy's and the idle operator's samples too


def test_a_scene_reset_resends_only_what_changed_and_leaves_nothing_behind():
    """Save and next rebuilds the scene: the robot's nodes keep their handles (its meshes are
    not sent again), the cabinet's frame moves to where the new seed put it, and a task
    switch removes every node of the old task's objects; the server keeps no node that the
    view does not own."""
    from hmc_app.teleop.address import free_port
    from hmc_app.teleop.app import TeleopApp

    app = TeleopApp("open_drawer", port=free_port())
    try:
        view = app.scene_view
        model = app.engine.sim.model
        robot = model.body_rootid[model.body("pelvis").id]
        robot_geoms = {g: h for g, h in view.geom_handles.items() if model.body_rootid[model.geom_bodyid[g]] == robot}
        assert len(robot_geoms) > 20
        cabinet = model.body("cabinet").id
        before = dict(view.geom_handles)
        app.reset_scene("open_drawer", "unseen", 7)
        assert app.scene_view is view
        model = app.engine.sim.model
        assert all(view.geom_handles[g] is h for g, h in robot_geoms.items())
        assert not any(h._impl.removed for h in robot_geoms.values())
        sim_pos = app.engine.sim.data.xpos[model.body("cabinet").id]
        assert np.allclose(view.frames[cabinet].position, sim_pos)
        app.reset_scene("lift_bottle", "seen", 0)
        model = app.engine.sim.model
        now = {id(h) for h in view.geom_handles.values()}
        gone = [h for h in before.values() if id(h) not in now]
        assert len(gone) >= 10 and all(h._impl.removed for h in gone)  # the cabinet's and drawer's geoms
        assert all(not h._impl.removed for h in view.geom_handles.values())
        assert "bottle" in {model.body(int(model.geom_bodyid[g])).name for g in view.geom_handles}
        owned = {h._impl.name for h in view.geom_handles.values()} | {f._impl.name for f in view.frames.values()}
        on_server = {n for n in app.server.scene._handle_from_node_name if n.startswith(view.root + "/body_")}
        assert on_server == owned
    finally:
        app.server.stop()


def test_the_page_says_why_a_script_gave_up(tmp_path):
    """Seen drawer, seed 1011: the multi-expert script's hand ends on the bar instead of
    behind it, its unlatching pull never bears on the bar and the operator gives up; the
    status line says so, with the event it waited for, instead of "script done". The page's
    recording holds one ``gave_up`` event after the unlatch's phase event, and its replay
    says the script gave up from that time on."""
    from hmc_app.record import read_episode
    from hmc_app.teleop.address import free_port
    from hmc_app.teleop.app import TeleopApp
    from hmc_app.teleop.replay import ReplayPage, replay_files

    app = TeleopApp("open_drawer", seed=1011, port=free_port())
    try:
        e = app.engine
        app.recording.folder = tmp_path.resolve()
        e.start_script("multi")
        app.recording.start("gives up")
        e.advance(16.0)
        assert e.script is not None and e.script.finished and e.script.gave_up, e.phase
        assert not e.sim.task_status().stages["pulled"]  # ground truth: the drawer stayed shut
        text = app.status_text(e.session.last)[0] + app.status_text(e.session.last)[1]
        assert "script gave up (unlatch: moved" in text, text
        path = app.recording.stop()
    finally:
        app.stop()
    assert path is not None
    ep = read_episode(path)
    gave = [ev for ev in ep.events if ev.kind == "gave_up"]
    unlatch = [ev for ev in ep.events if ev.kind == "phase" and ev.data.get("phase") == "unlatch"]
    assert len(gave) == 1 and gave[0].data["phase"] == "unlatch" and "not sensed" in gave[0].data["why"]
    assert len(unlatch) == 1 and unlatch[0].time + 2.9 < gave[0].time  # after the 3 s the pull had
    page = ReplayPage(replay_files([path]), port=free_port())
    try:
        page.seek(gave[0].time - 0.5)
        assert "phase **unlatch** ·" in page.now.content, page.now.content
        page.seek(float(ep.time[-1]))
        assert "phase **unlatch** (the script gave up)" in page.now.content, page.now.content
    finally:
        page.stop()
