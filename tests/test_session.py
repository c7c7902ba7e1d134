"""ControlSession: operator commands reach the robot; the true palm force is the
simulator's contact force; head-camera requests per owner."""

from __future__ import annotations

import numpy as np
import pytest

from hmc_app.control import ControlTargets, ExpertProfiles, HybridForcePositionProfile
from hmc_app.errors import CommandError, ConfigError
from hmc_app.session import ControlSession, OperatorCommand
from hmc_app.sim.simulation import Simulation
from tests.test_control import TABLE_POSE, ArmScene, _table_rig


def _stream(session: ControlSession, cmd: OperatorCommand, seconds: float, every: int = 10) -> None:
    """Send `cmd` at 50 Hz (every 10th tick) as an operator would, for `seconds`."""
    for k in range(int(round(seconds / session.sim.control_dt))):
        if k % every == 0:
            session.command(cmd)
        session.step()


def test_the_watchdog_stops_a_session_whose_operator_went_quiet():
    session = ControlSession(Simulation(ArmScene(TABLE_POSE)))
    session.command(session.hold_command())
    session.run(0.6)
    assert session.last is not None
    assert session.last.mode == "damping: watchdog"


def test_an_operator_command_moves_the_palm_and_is_recorded():
    session = ControlSession(Simulation(ArmScene(TABLE_POSE)))
    hold = session.hold_command()
    target = hold.targets.palm_position.copy()
    target[1, 2] += 0.05
    cmd = OperatorCommand(
        ControlTargets(hold.targets.q_d, palm_position=target, palm_rotation=hold.targets.palm_rotation),
        ExpertProfiles(),
        np.array([0, 0, 1, 0]),
        modality=2,
    )
    seen = []
    session.listeners.append(seen.append)
    _stream(session, cmd, 1.5)
    assert len(seen) == 750 and seen[-1].command is cmd and seen[-1].mode == "active"
    p = session.sim.data.site("right_palm").xpos
    pelvis = session.sim.data.xpos[session.sim.model.body("pelvis").id]
    rot = session.sim.data.xmat[session.sim.model.body("pelvis").id].reshape(3, 3)
    assert np.linalg.norm(rot.T @ (p - pelvis) - target[1]) < 0.02
    assert seen[0].task is not None and seen[1].task is None  # sampled every 10 ticks


def test_true_palm_force_is_the_table_reaction_while_pressing():
    rig = _table_rig()  # reuse the table scene of the controller tests
    session = ControlSession(rig.sim)
    hold = session.hold_command()
    profiles = ExpertProfiles(hybrid=HybridForcePositionProfile.pressing("right", [0.0, 0.0, -1.0], 15.0))
    _stream(session, OperatorCommand(hold.targets, profiles, np.array([0, 0, 0, 1]), modality=3), 1.5)
    assert session.last is not None
    truth = session.last.palm_force_truth
    assert truth[1, 2] > 13.0 and np.linalg.norm(truth[0]) < 0.5  # the table pushes the right hand up
    np.testing.assert_allclose(session.last.palm_wrench_estimate[1, 2], truth[1, 2], rtol=0.1)


def test_a_push_on_the_hand_moves_the_palm_is_felt_by_the_estimator_and_ends_when_removed():
    from hmc_app.demos.hand_pushes import HandPushes

    def arm():
        session = ControlSession(Simulation(ArmScene(TABLE_POSE)))
        hold = session.hold_command()
        return session, OperatorCommand(hold.targets, ExpertProfiles(), np.array([0, 0, 1, 0]), modality=2)

    pushed, cmd = arm()
    ref, ref_cmd = arm()
    hand = HandPushes.body_names(pushed.sim.model)[1]
    assert hand == "right_wrist_yaw_link"

    def palm_offset():
        return pushed.sim.data.site("right_palm").xpos - ref.sim.data.site("right_palm").xpos

    for s, c in ((pushed, cmd), (ref, ref_cmd)):
        _stream(s, c, 0.5)
    pushed.sim.apply_external_force(hand, [0.0, 20.0, 0.0])
    for s, c in ((pushed, cmd), (ref, ref_cmd)):
        _stream(s, c, 0.6)
    moved = palm_offset()
    assert pushed.last is not None
    assert moved[1] > 0.03 and abs(moved[0]) < 0.01 and abs(moved[2]) < 0.01, moved  # along the push
    assert np.allclose(pushed.last.palm_force_truth, 0.0)  # no contact: the push is not a contact force
    np.testing.assert_allclose(pushed.last.palm_wrench_estimate[1, :3], [0.0, 20.0, 0.0], atol=1.5)
    pushed.sim.apply_external_force(hand, np.zeros(3))
    for s, c in ((pushed, cmd), (ref, ref_cmd)):
        _stream(s, c, 1.0)
    assert np.linalg.norm(palm_offset()) < 0.003  # the impedance brings the hand back
    assert np.linalg.norm(pushed.last.palm_wrench_estimate[1, :3]) < 0.5


@pytest.mark.parametrize(
    "body, force, message",
    [
        ("no_such_body", [0.0, 0.0, 1.0], "unknown body"),
        ("right_wrist_yaw_link", [0.0, np.nan, 1.0], "3 finite numbers"),
        ("right_wrist_yaw_link", [1.0, 2.0], "3 finite numbers"),
    ],
)
def test_a_bad_external_force_is_refused_and_the_previous_push_stays(body, force, message):
    sim = Simulation(ArmScene(TABLE_POSE))
    hand = sim.model.body("right_wrist_yaw_link").id
    sim.apply_external_force("right_wrist_yaw_link", [0.0, 5.0, 0.0])
    with pytest.raises(CommandError, match=message):
        sim.apply_external_force(body, force)
    np.testing.assert_array_equal(sim.data.xfrc_applied[hand], [0.0, 5.0, 0.0, 0.0, 0.0, 0.0])
    sim.reset()
    assert not sim.data.xfrc_applied.any()


def test_camera_requests_per_owner_render_at_the_fastest_and_release_only_their_own(empty_sim):
    session = ControlSession(empty_sim, camera_every=50)
    assert session.camera_every == 50 and session.camera_requests == {"session": 50}
    session.request_camera("recording", 20)
    session.request_camera("policy", 25)
    assert session.camera_every == 20  # the fastest request
    session.release_camera("recording")
    assert session.camera_every == 25  # the policy's request stays in force
    session.request_camera("policy", 0)  # 0 withdraws, like release
    session.release_camera("nobody")  # releasing without a request is harmless
    assert session.camera_every == 50
    session.camera_every = 0  # assigning sets the session's own request only
    assert session.camera_every == 0 and session.camera_requests == {}
    session.request_camera("recording", 10)
    seen = []
    session.listeners.append(lambda rec: seen.append(rec.state.rgb is not None))
    session.run(0.1)
    assert sum(seen) == 5 and seen[0] and seen[10]
    session.release_camera("recording")
    session.run(0.02)
    assert sum(seen) == 5  # no images once nobody asks
    with pytest.raises(ConfigError):
        session.request_camera("x", -1)


def test_the_base_stops_walking_when_the_watchdog_damps_and_walks_again_on_a_new_command():
    import dataclasses

    session = ControlSession(Simulation("lift_bottle", seed=0))
    hold = session.hold_command()
    walk = dataclasses.replace(hold, whole_body=dataclasses.replace(hold.whole_body, vx=0.2))
    pelvis = lambda: session.sim.data.xpos[session.sim.model.body("pelvis").id].copy()  # noqa: E731

    _stream(session, walk, 1.0)
    a = pelvis()
    _stream(session, walk, 0.5)
    walked = pelvis()[0] - a[0]
    session.run(0.8)  # the operator goes quiet: the watchdog damps after 0.5 s
    assert session.last is not None
    assert session.last.mode == "damping: watchdog"
    b = pelvis()
    session.run(0.5)
    drift = np.linalg.norm(pelvis()[:2] - b[:2])
    assert walked > 0.05 and drift < 0.01, (walked, drift)
    _stream(session, walk, 1.0)
    c = pelvis()
    _stream(session, walk, 0.5)
    assert pelvis()[0] - c[0] > 0.05  # the same command resumes the walk
