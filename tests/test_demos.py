"""Scripted demonstrators: both kinds drive the real session; short episodes only."""

from __future__ import annotations

import numpy as np
import pytest

from hmc_app.cli import main
from hmc_app.control import EXPERTS
from hmc_app.demos import make_expert, run_episode
from hmc_app.demos.hand_pushes import HandPushes, PushConfig
from hmc_app.errors import ConfigError
from hmc_app.session import ControlSession
from hmc_app.sim.simulation import Simulation


@pytest.mark.parametrize(
    "task, stage, modalities",
    [
        ("wipe_table", "first_erased", {"position", "hybrid"}),
        ("lift_bottle", "lifted", {"position", "cartesian_impedance"}),
        ("open_drawer", "pulled", {"position", "joint_impedance", "cartesian_impedance"}),
    ],
)
def test_a_multi_expert_episode_reaches_the_task_stage_on_a_seen_seed(task, stage, modalities):
    result = run_episode(task, "multi", "seen", 0, stop_on=stage)
    assert result.stages[stage], result
    assert result.failure == f"stopped: stage {stage} reached", result
    used = {EXPERTS[i] for i, n in enumerate(result.modality_ticks) if n > 0}
    assert used == modalities


def test_the_position_only_kind_runs_the_position_expert_throughout():
    records = []
    run_episode("lift_bottle", "position", "seen", 0, max_time=2.0, listener=records.append)
    commanded = [r for r in records if r.command is not None]
    assert len(commanded) > 900
    assert all(r.command.modality == 0 for r in commanded)
    assert all(np.array_equal(r.command.weights, [1.0, 0.0, 0.0, 0.0]) for r in commanded)
    settled = [r.weights for r in commanded[400:]]  # after the controller's 50 ms weight filter
    np.testing.assert_allclose(settled, np.tile([1.0, 0.0, 0.0, 0.0], (len(settled), 1)), atol=1e-6)


def test_a_compliant_episode_runs_only_the_cartesian_impedance_expert_to_the_end_of_its_script(tmp_path):
    from hmc_app.demos.demos import recorder_available
    from hmc_app.demos.scripted_expert import COMPLIANT_ROT_STIFFNESS, COMPLIANT_STIFFNESS

    records = []
    result = run_episode("lift_bottle", "compliant", "seen", 0, out=tmp_path, listener=records.append)
    # The whole script played: every segment entered in order, ended by the task's success
    # (during the final hold) or by the script's end, not by an error or a cut.
    expert = make_expert("lift_bottle", "compliant", seed=0)
    expert.reset(ControlSession(Simulation("lift_bottle", seed=0)))
    assert result.phases == tuple(seg.name for seg in expert.segments) == ("reach", "squeeze", "lift", "hold")
    assert result.success or result.failure == "script finished", result
    cart = EXPERTS.index("cartesian_impedance")
    assert result.modality_ticks[cart] == sum(result.modality_ticks) > 0
    # What the controller ran, tick by tick: the Cartesian-impedance expert alone once the
    # controller's 50 ms weight filter has let go of the hold command's expert.
    commanded = [r for r in records if r.command is not None]
    assert all(r.command.modality == cart for r in commanded)
    settled = [r.weights for r in commanded[400:]]
    np.testing.assert_allclose(settled, np.tile(np.eye(4)[cart], (len(settled), 1)), atol=1e-6)
    if not recorder_available():
        return
    from hmc_app.record import read_episode

    assert result.path is not None
    ep = read_episode(result.path)
    assert ep.meta["expert_kind"] == "compliant"
    np.testing.assert_array_equal(ep.command.modality, cart)
    np.testing.assert_array_equal(ep.command.weights, np.tile(np.eye(4)[cart], (len(ep.command), 1)))
    assert set(ep.status.modality[ep.status.modality >= 0]) == {cart}
    np.testing.assert_allclose(ep.status.weights[-1], np.eye(4)[cart], atol=1e-6)
    # One fixed stiffness for the whole episode: translational K on every axis, both hands.
    k = ep.profiles["cartesian_impedance.stiffness"].reshape(len(ep.profiles), 2, 6)
    np.testing.assert_array_equal(k[..., :3], COMPLIANT_STIFFNESS)
    np.testing.assert_array_equal(k[..., 3:], COMPLIANT_ROT_STIFFNESS)


def test_multi_expert_weights_move_smoothly_between_experts():
    records = []
    run_episode("wipe_table", "multi", "seen", 0, max_time=4.5, listener=records.append)  # approach, press, wipe
    w = np.array([r.command.weights for r in records if r.command is not None])
    steps = np.abs(np.diff(w, axis=0)).max(axis=1)
    assert steps.max() < 0.1  # a 0.4 s ramp at 50 Hz: 0.05 per command, never a jump
    assert (w[:, 0] > 0.99).any() and (w[:, 3] > 0.99).any()  # position approach, hybrid press
    assert ((w[:, 0] > 0.2) & (w[:, 3] > 0.2)).any()  # a blend in between


def _estimate(task: str, kind: str, seed: int) -> dict:
    session = ControlSession(Simulation(task, seed=seed))
    expert = make_expert(task, kind, seed=seed)
    expert.reset(session)
    return expert.estimate


def test_the_perception_noise_is_deterministic_from_the_seed():
    a = _estimate("lift_bottle", "multi", 3)
    b = _estimate("lift_bottle", "position", 3)  # same noise for both kinds: paired episodes
    c = _estimate("lift_bottle", "multi", 4)
    np.testing.assert_array_equal(a["bottle_center"], b["bottle_center"])
    assert a["radius"] == b["radius"]
    assert not np.array_equal(a["bottle_center"], c["bottle_center"])
    session = ControlSession(Simulation("lift_bottle", seed=3))
    truth = session.sim.data.xpos[session.sim.model.body("bottle").id]
    pelvis = session.sim.data.xpos[session.sim.model.body("pelvis").id]
    error = a["bottle_center"] - (truth - pelvis)
    assert 0 < np.abs(error).max() <= 0.03  # a few centimetres, clipped at 3 cm


def test_an_unknown_kind_is_a_config_error():
    with pytest.raises(ConfigError):
        make_expert("wipe_table", "stiff")


def test_hand_pushes_are_drawn_from_the_seed_and_never_overlap_on_a_hand():
    cfg = PushConfig(force=20.0, rate=2.0, duration=0.3, start=1.0)
    a, again, other = HandPushes(cfg, 7, 30.0), HandPushes(cfg, 7, 30.0), HandPushes(cfg, 8, 30.0)
    assert len(a.pushes) > 20
    assert [(t, h) for t, h, _ in a.pushes] == [(t, h) for t, h, _ in again.pushes]
    assert [t for t, _, _ in a.pushes] != [t for t, _, _ in other.pushes]
    assert {h for _, h, _ in a.pushes} == {0, 1}
    for hand in (0, 1):
        starts = [t for t, h, _ in a.pushes if h == hand]
        assert np.all(np.diff(starts) >= cfg.duration)
    assert all(1.0 < t < 30.0 and 10.0 - 1e-9 <= np.linalg.norm(f) <= 20.0 for t, _, f in a.pushes)
    t0, hand, peak = a.pushes[0]
    assert not a.forces(t0 - 1e-3).any() and not a.forces(t0 + cfg.duration + 1e-3)[hand].any()
    np.testing.assert_allclose(a.forces(t0 + cfg.duration / 2)[hand], peak)
    assert HandPushes(PushConfig(force=20.0, hands="right"), 7, 30.0).pushes[0][1] == 1
    assert HandPushes(PushConfig(), 7, 30.0).pushes == []  # force 0: none


def test_a_pushed_demo_keeps_the_experts_labels_until_the_push_and_records_every_push(tmp_path):
    from hmc_app.demos.demos import recorder_available

    push = PushConfig(force=20.0, rate=1.0, start=0.5, hands="right")
    runs = {}
    for name, p in (("pushed", push), ("clean", None)):
        ticks = []
        result = run_episode(
            "lift_bottle", "multi", "seen", 0, max_time=4.0, push=p, listener=ticks.append, out=tmp_path / name
        )
        runs[name] = (result, ticks)
    (pushed, ticks), (clean, ref) = runs["pushed"], runs["clean"]
    assert pushed.pushes >= 1 and clean.pushes == 0
    first = HandPushes(push, 0, 4.0).pushes[0][0]
    before = int(first / 0.002)
    # The same scene, perception error and script: identical commands until the first push.
    assert all(
        a.command is b.command or a.command.targets.palm_position.tobytes() == b.command.targets.palm_position.tobytes()
        for a, b in zip(ticks[:before], ref[:before])
    )
    felt = max(
        np.linalg.norm(a.palm_wrench_estimate[1, :3] - b.palm_wrench_estimate[1, :3]) for a, b in zip(ticks, ref)
    )
    assert felt > 5.0  # the robot's own estimate feels the push
    if recorder_available():
        from hmc_app.record import read_episode

        ep = read_episode(pushed.path)
        events = [e for e in ep.events if e.kind == "push"]
        assert len(events) == pushed.pushes and all(e.data["hand"] == "right" for e in events)
        assert events[0].time == pytest.approx(first, abs=0.004)
        assert ep.meta["push_force_n"] in (20.0, "20.0") and "push_force_n" not in read_episode(clean.path).meta


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--task", "nope", "--experts", "multi", "--episodes", "1"], "unknown task"),
        (["--task", "wipe_table", "--experts", "stiff", "--episodes", "1"], "unknown expert kind"),
        (["--task", "wipe_table", "--experts", "multi", "--variation", "odd", "--episodes", "1"], "unknown variation"),
        (["--task", "wipe_table", "--experts", "multi", "--episodes", "0"], "--episodes"),
        (["--task", "wipe_table", "--experts", "multi", "--episodes", "2", "--workers", "0"], "--workers"),
        (["--task", "wipe_table", "--experts", "multi", "--episodes", "1", "--push-force", "-1"], "--push-force"),
        (
            ["--task", "wipe_table", "--experts", "multi", "--episodes", "1", "--push-force", "5", "--push-rate", "0"],
            "--push-rate",
        ),
        (["--task", "wipe_table", "--experts", "multi", "--episodes", "1", "--push-hands", "feet"], "--push-hands"),
    ],
)
def test_hmc_demos_rejects_bad_arguments_with_one_line(argv, message, capsys, tmp_path):
    assert main(["demos", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hmc: error:") and message in err[-1]
    assert not any("Traceback" in line for line in err)


def test_hmc_demos_runs_episodes_in_parallel_and_prints_rates(capsys, tmp_path):
    code = main(
        [
            "demos",
            "--task",
            "lift_bottle",
            "--experts",
            "multi",
            "--episodes",
            "2",
            "--workers",
            "2",
            "--out",
            str(tmp_path),
            "--no-progress",
            "--camera-every",
            "0",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    from hmc_app.demos.demos import recorder_available

    if recorder_available():
        assert sorted(p.name for p in tmp_path.glob("*.mcap")) == [
            "lift_bottle_multi_seen_00000.mcap",
            "lift_bottle_multi_seen_00001.mcap",
        ]
    assert "lift_bottle multi seen: success" in out and "/2 =" in out
    assert "stages:" in out


def test_a_demo_with_its_camera_in_a_process_records_the_same_episode(tmp_path):
    """The head camera rendered by a camera process while the loop runs on: the recording
    has every frame, each at its tick's time and byte for byte the JPEG of the in-loop
    render, and the same ticks (the frames still rendering at the end are waited for)."""
    from hmc_app.record import read_episode

    runs = {}
    for proc in (False, True):
        r = run_episode(
            "lift_bottle",
            "multi",
            "seen",
            0,
            out=tmp_path / str(proc),
            max_time=0.6,
            camera_every=20,
            camera_process=proc,
        )
        assert r.path is not None
        runs[proc] = read_episode(r.path)
    inline, child = runs[False], runs[True]
    assert len(inline.images) == 15  # 0.6 s at 25 Hz
    assert np.array_equal(child.images.times, inline.images.times)
    assert all(child.images.jpeg(i) == inline.images.jpeg(i) for i in range(len(inline.images)))
    assert np.array_equal(child.state.q, inline.state.q) and np.array_equal(child.motor.tau_ff, inline.motor.tau_ff)
