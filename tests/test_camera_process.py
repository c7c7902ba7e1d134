"""The head camera rendered off the control loop (`hmc_app.sim.camera_process`): its frames
are MuJoCo's own render of the tick they are stamped with, a recording stores them at that
tick's time, and a camera process that dies leaves the robot rendering on its own thread."""

from __future__ import annotations

import os
import signal
import time

import mujoco
import numpy as np

from hmc_app.bench.page_driver import wait_for
from hmc_app.record import EpisodeMeta, EpisodeRecorder, read_episode
from hmc_app.robot.g1_constants import HEAD_CAMERA
from hmc_app.session import ControlSession
from hmc_app.sim import SimRobot, Simulation
from hmc_app.sim.camera_process import SLOTS, WAITING

SIZE = (240, 424)


def _render(model, state: tuple[np.ndarray, np.ndarray, np.ndarray], renderer) -> np.ndarray:
    """MuJoCo's render of a (qpos, mocap_pos, mocap_quat) state, posed by its kinematics."""
    d = mujoco.MjData(model)
    d.qpos[:], d.mocap_pos[:], d.mocap_quat[:] = state
    mujoco.mj_kinematics(model, d)
    mujoco.mj_camlight(model, d)
    renderer.update_scene(d, camera=HEAD_CAMERA)
    return renderer.render()


def _state(sim: Simulation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = sim.data
    return d.qpos.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()


def test_a_frame_from_the_camera_process_is_the_render_of_its_own_tick():
    sim = Simulation("lift_bottle")
    robot = SimRobot(sim, camera_size=SIZE, camera_process=True)
    renderer = mujoco.Renderer(sim.model, *SIZE)
    try:
        proc = robot.camera_process
        assert proc is not None
        states, frames = {round(sim.time, 6): _state(sim)}, []
        assert robot.read(camera=True).rgb is None and not proc.ready  # waits for the child to be ready
        sim.step()
        assert wait_for(lambda: proc.ready, 60)
        for tick in range(200):
            camera = tick % 20 == 0
            if camera:
                states[round(sim.time, 6)] = _state(sim)
            st = robot.read(camera=camera)
            assert st.rgb is None or (st.rgb_time is not None and st.rgb_time < sim.time)  # never at once
            if st.rgb is not None:
                frames.append((st.rgb_time, st.rgb))
            sim.step()
            time.sleep(0.002)
        while proc.pending:
            frame = proc.wait(30)
            assert frame is not None
            frames.append(frame)
        assert [round(t, 6) for t, _ in frames] == sorted(states)  # every frame, in order
        for t, image in frames:
            assert np.array_equal(image, _render(sim.model, states[round(t, 6)], renderer)), t
        assert frames[0][1].std() > 10  # a real picture
    finally:
        robot.close()
        renderer.close()


def test_a_recording_stores_each_frame_at_the_time_of_the_tick_it_shows(tmp_path):
    sim = Simulation("lift_bottle")
    session = ControlSession(sim, camera_every=20, camera_process=True)
    proc = session.robot.camera_process
    assert proc is not None and wait_for(lambda: proc.ready, 60)  # a page's scene is up for a while first
    states = {}
    rec = EpisodeRecorder("cam", folder=tmp_path, meta=EpisodeMeta.from_session(session), chunk_seconds=0.25)
    rec.attach(session)
    hold = session.hold_command()
    renderer = mujoco.Renderer(sim.model, *SIZE)
    try:
        for i in range(400):
            if i % 10 == 0:
                session.command(hold)
            if i % 20 == 0:
                states[round(sim.time, 6)] = _state(sim)  # the state the tick's frame will show
            session.step()
            time.sleep(0.002)
        ep = read_episode(rec.close())
        times = [round(float(t), 6) for t in ep.images.times]
        assert len(times) >= len(states) - SLOTS  # the last frames may still have been rendering
        assert times == sorted(times) and set(times) <= set(states)
        for i in (0, len(times) // 2, len(times) - 1):
            truth = _render(sim.model, states[times[i]], renderer).astype(float)
            assert np.abs(ep.images[i].astype(float) - truth).mean() < 3.0  # JPEG of the same picture
    finally:
        session.robot.close()
        renderer.close()


def test_when_the_camera_process_dies_the_robot_renders_on_its_own_again():
    sim = Simulation("lift_bottle")
    robot = SimRobot(sim, camera_size=SIZE, camera_process=True)
    try:
        proc = robot.camera_process
        assert proc is not None and wait_for(lambda: proc.ready, 60)
        assert robot.read(camera=True).rgb is None and proc.wait(30) is not None  # it works
        pid = proc._process.pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        proc._process.join(10)
        st = robot.read(camera=True)  # the hand-over fails: this tick's frame is rendered here
        assert st.rgb is not None and st.rgb_time == sim.time and st.rgb.std() > 10
        sim.step()
        st = robot.read(camera=True)  # and from now on every frame
        assert robot.camera_process is None and "gone" in str(robot.camera_error)
        assert st.rgb is not None and st.rgb_time == sim.time
    finally:
        robot.close()


def test_frames_the_process_cannot_take_are_rendered_in_the_tick_and_come_back_in_tick_order():
    """A camera asked for every tick outruns the child: states wait for it, and past
    `WAITING` of them the robot renders the frame itself and queues it behind those in
    flight; every frame comes back, in tick order, each the render of its own tick."""
    sim = Simulation("lift_bottle")
    robot = SimRobot(sim, camera_size=SIZE, camera_process=True)
    renderer = mujoco.Renderer(sim.model, *SIZE)
    try:
        proc = robot.camera_process
        assert proc is not None and wait_for(lambda: proc.ready, 60)
        states, frames = {}, []
        for _ in range(WAITING + 40):
            states[round(sim.time, 6)] = _state(sim)
            st = robot.read(camera=True)
            if st.rgb is not None:
                frames.append((st.rgb_time, st.rgb))
            sim.step()
        while proc.pending:
            frame = proc.wait(30)
            assert frame is not None
            frames.append(frame)
        assert proc.behind > 0  # some frames were rendered in the tick
        assert [round(t, 6) for t, _ in frames] == sorted(states)
        for t, image in [*frames[:: max(1, len(frames) // 8)], frames[-1]]:
            assert np.array_equal(image, _render(sim.model, states[round(t, 6)], renderer)), t
    finally:
        robot.close()
        renderer.close()


def test_a_page_recording_stopped_while_frames_render_keeps_every_frame_up_to_its_last_tick(tmp_path):
    """The page records with the camera process; stopping waits for the frames still
    rendering, so the recording holds a frame for every camera tick from its first tick to
    its last (before, the last one or two were not in it)."""
    from hmc_app.teleop.engine import TeleopEngine
    from hmc_app.teleop.recording import RECORD_CAMERA_EVERY, RecordingControl

    engine = TeleopEngine("lift_bottle", realtime=True)
    proc = engine.session.robot.camera_process
    assert proc is not None
    try:
        engine.runner.start()
        assert wait_for(lambda: proc.ready, 60)
        rc = RecordingControl(engine, folder=tmp_path)
        rc.start("grace")
        time.sleep(1.5)
        path = rc.stop()
    finally:
        engine.runner.stop()
    assert path is not None
    ep = read_episode(path)
    ticks = np.round(ep.time / engine.sim.control_dt).astype(int)
    camera_ticks = [t for t in range(ticks[0], ticks[-1] + 1) if t % RECORD_CAMERA_EVERY == 0]
    shown = np.round(ep.images.times / engine.sim.control_dt).astype(int)
    assert len(camera_ticks) >= 20 and list(shown) == camera_ticks
