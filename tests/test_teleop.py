"""Headless teleop: the engine the page drives, without a browser."""

from __future__ import annotations

import numpy as np
import pytest

from hmc_app.control import EXPERTS
from hmc_app.errors import ConfigError
from hmc_app.teleop.engine import TeleopEngine
from hmc_app.teleop.operator_state import OperatorState

RATE_LIMIT_PER_TICK = 2.0  # [N m] per 2 ms tick (1000 N m/s)
REACH = np.array([0.06, 0.0, 0.08])  # a 10 cm move, forward and up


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
    cmd = engine.operator_tick()
    np.testing.assert_allclose(cmd.targets.palm_position, p_local)
    taus = []
    engine.session.listeners.append(lambda rec: taus.append(rec.motor.tau_ff.copy()))
    engine.advance(0.5)
    assert engine.session.controller.status.mode == "active"
    assert np.abs(np.diff(np.array(taus), axis=0)).max() <= RATE_LIMIT_PER_TICK + 1e-9
    assert np.linalg.norm(engine.snapshot().palm_pos - palm_before, axis=1).max() < 0.03


def test_rebuild_switches_the_task_and_keeps_operator_settings():
    engine = _engine("hybrid")
    engine.operator.set_cartesian_gains(0, stiffness=500.0)
    engine.rebuild("wipe_table", "unseen", 3)
    assert engine.sim.task.name == "wipe_table" and engine.seed == 3
    assert engine.operator.cartesian_stiffness[0] == 500.0
    assert engine.operator.mode == "hybrid"
    engine.advance(0.1)


def test_policy_mode_drives_the_robot_and_hands_back_to_the_gizmos(tmp_path):
    """A checkpoint (random weights are enough here) takes over the session's commands at
    its own rate with the head camera rendered for it; stopping returns to the gizmos."""
    import torch

    from hmc_app.policy.bench import _config
    from hmc_app.policy.checkpoint import save_checkpoint
    from hmc_app.policy.hmc_policy import HMCPolicy

    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "policy", HMCPolicy(_config("tiny", 32, 4)), meta={"stage": "test", "step": 0})
    engine = TeleopEngine("lift_bottle", realtime=False)
    engine.advance(0.1)
    assert "policy" in engine.start_policy(str(ckpt))
    engine.advance(0.5)
    rec = engine.session.last
    assert rec.command is engine.last_command and rec.mode == "active"
    assert engine.session.camera_every == engine.policy.ticks_per_action
    assert engine.policy._image.std() > 0  # the policy saw the head camera
    np.testing.assert_allclose(rec.command.weights.sum(), 1.0)
    engine.stop_policy()
    assert engine.policy is None and engine.session.camera_every == 0
    engine.advance(0.1)
    assert engine.session.last.command is engine.last_command and engine.last_command.modality == engine.operator.modality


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
    ep = read_episode(saved)
    assert ep.meta["source"] == "teleop" and ep.meta["robot_sha256"] and ep.result["success"] is True
    assert len(ep.images) == pytest.approx(0.5 / (RECORD_CAMERA_EVERY * engine.sim.control_dt), abs=1)
