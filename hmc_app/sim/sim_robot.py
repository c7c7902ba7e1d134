"""`SimRobot`: the simulator behind the `RobotInterface` a real G1 would present.

It reports only what SDK2's LowState carries (joint angles, velocities, applied torques,
IMU, motor temperatures, and the head camera on request) and takes only `MotorCommand`s.
The whole-body stand-in drives the legs underneath, as the real robot's locomotion
controller would.
"""

from __future__ import annotations

import numpy as np

from hmc_app.robot.g1_constants import HEAD_CAMERA, UPPER_BODY_JOINTS
from hmc_app.robot.robot_interface import MotorCommand, RobotInterface, RobotState
from hmc_app.sim.camera_process import CameraProcess
from hmc_app.sim.simulation import Simulation
from hmc_app.sim.whole_body import WholeBodyCommand

__all__ = ["SimRobot"]


class SimRobot(RobotInterface):
    """A `RobotInterface` over a `Simulation`. `step()` advances one 500 Hz control tick
    (a real robot advances on its own clock)."""

    def __init__(
        self, sim: Simulation, *, camera_size: tuple[int, int] = (240, 424), camera_process: bool = False
    ) -> None:
        self.sim = sim
        self.control_dt = sim.control_dt
        self.camera_size = camera_size  # (height, width) of images returned by read(camera=True)
        self._renderer = None
        self._pose = None  # the camera's own MjData (posed from the tick's state)
        self.camera_error: str | None = None  # why the camera process stopped, if it did
        self.camera_process: CameraProcess | None = (
            CameraProcess(sim.model, HEAD_CAMERA, camera_size) if camera_process else None
        )
        m = sim.model
        self._quat_adr = m.sensor_adr[m.sensor("imu_quat").id]
        self._gyro_adr = m.sensor_adr[m.sensor("imu_gyro").id]
        self._acc_adr = m.sensor_adr[m.sensor("imu_acc").id]

    def read(self, *, camera: bool = False, same_tick: bool = False) -> RobotState:
        """The robot's state now. With ``camera``, a head-camera image of this tick: in
        `rgb` at once (without a camera process, or with ``same_tick``), or handed to the
        camera process, and a later reading carries the frame in `rgb` with its tick's time
        in `rgb_time` (the loop never waits for it; if the process fails, frames are
        rendered here again). `rgb_time` is the image's tick time in both cases."""
        sim = self.sim
        d = sim.data
        rgb = rgb_time = None
        proc = self.camera_process
        if proc is not None and not proc.alive and not proc.pending:
            self.camera_error = proc.error
            proc.close()
            proc = self.camera_process = None
        if camera and (proc is None or same_tick or not proc.submit(sim.time, d)):
            image = self.render_head_camera()
            if proc is not None and proc.pending and not same_tick:
                proc.queue(sim.time, image)  # behind the frames still rendering
            else:
                rgb, rgb_time = image, sim.time
        if rgb is None and proc is not None and proc.pending:
            frame = proc.poll()
            if frame is not None:
                rgb_time, rgb = frame
        return RobotState(
            time=sim.time,
            joints=UPPER_BODY_JOINTS,
            q=sim.upper_qpos(),
            dq=sim.upper_qvel(),
            tau=sim.upper_torque(),
            imu_quat=d.sensordata[self._quat_adr : self._quat_adr + 4].copy(),
            imu_gyro=d.sensordata[self._gyro_adr : self._gyro_adr + 3].copy(),
            imu_acc=d.sensordata[self._acc_adr : self._acc_adr + 3].copy(),
            motor_temperature=sim.upper_temperature(),
            rgb=rgb,
            rgb_time=rgb_time,
        )

    def finish_camera(self, timeout: float = 120.0) -> list[tuple[float, np.ndarray]]:
        """The camera process's frames still rendering or waiting, in tick order, once they
        are done (time [s], image): what a recording of the last ticks still needs. Frames
        the process cannot finish (it failed, or `timeout` [s] passed) are rendered here,
        from the states they were submitted with, so none is lost. Empty without a camera
        process."""
        proc = self.camera_process
        return [] if proc is None else proc.finish(timeout, self._render_state)

    def write(self, command: MotorCommand) -> None:
        self.sim.set_upper_command(command)

    def command_whole_body(self, command: WholeBodyCommand) -> None:
        """Send base velocity / height / waist commands to the lower-body controller."""
        self.sim.set_whole_body(command)

    def step(self) -> None:
        self.sim.step()

    def render_head_camera(self) -> np.ndarray:
        """RGB image (H, W, 3) uint8 from the D435i-like head camera (needs an OpenGL
        context: set MUJOCO_GL=egl on a machine without a screen), of the state now: a
        scratch MjData posed by this tick's `qpos` and mocap poses (`mj_kinematics`,
        `mj_camlight`), as the camera process poses its own (after `mj_step` the
        simulator's body poses are those of the step's start)."""
        d = self.sim.data
        return self._render(d.qpos, d.mocap_pos, d.mocap_quat)

    def _render_state(self, state: np.ndarray) -> np.ndarray:
        """The head camera of a state as `CameraProcess` holds it (qpos, mocap positions,
        mocap quaternions, flat)."""
        m = self.sim.model
        nq, nm = m.nq, m.nmocap
        return self._render(state[:nq], state[nq : nq + 3 * nm].reshape(nm, 3), state[nq + 3 * nm :].reshape(nm, 4))

    def _render(self, qpos: np.ndarray, mocap_pos: np.ndarray, mocap_quat: np.ndarray) -> np.ndarray:
        import mujoco

        m = self.sim.model
        if self._renderer is None:
            h, w = self.camera_size
            self._renderer = mujoco.Renderer(m, height=h, width=w)
        pose = self._pose
        if pose is None:
            pose = self._pose = mujoco.MjData(m)
        pose.qpos[:] = qpos
        pose.mocap_pos[:] = mocap_pos
        pose.mocap_quat[:] = mocap_quat
        mujoco.mj_kinematics(m, pose)
        mujoco.mj_camlight(m, pose)
        self._renderer.update_scene(pose, camera=HEAD_CAMERA)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self.camera_process is not None:
            self.camera_process.close()
            self.camera_process = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
