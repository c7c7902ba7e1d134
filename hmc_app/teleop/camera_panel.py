"""The head camera on the page: what the VR operator of the paper looks through and what
the policy sees.

The live view is rendered off the control loop: a thread of the panel's own poses a
private copy of the scene (`HeadCameraView`: its own MjData, set from the simulator's
latest `SceneSnapshot`, positions only) and renders the head camera from it at
`CAMERA_PANEL_RATE`, so the 500 Hz simulation thread never waits for a software-GL render
(about 30 ms on a 2-core CPU). In policy mode the panel shows instead the frame the policy
predicted its last chunk from, at the policy's resolution, scaled up. Hidden, it renders
nothing and costs nothing.

"Draw contact forces" (on by default) adds the estimated force on each palm to the live
view as an orange arrow in the rendered scene itself (a MuJoCo arrow geom from the palm,
`FORCE_SCALE` m per N as on the 3-D view), so it is hidden where the scene hides the palm
and drawn where the hand is in view; forces under `MIN_ARROW_FORCE` draw nothing.
"""

from __future__ import annotations

import threading
import time

import mujoco
import numpy as np

from hmc_app.geometry import quaternion_wxyz_to_matrix
from hmc_app.robot.g1_constants import HEAD_CAMERA
from hmc_app.teleop.scene_view import FORCE_SCALE

__all__ = ["CameraPanel", "HeadCameraView", "CAMERA_PANEL_RATE", "MIN_ARROW_FORCE"]

#: Live head-camera frames per second on the panel.
CAMERA_PANEL_RATE = 5.0
#: [N] a palm force below this draws no arrow on the camera view.
MIN_ARROW_FORCE = 0.5
_ARROW_RGBA = np.array([1.0, 0.55, 0.0, 1.0], dtype=np.float32)  # the estimate's orange
_ARROW_WIDTH = 0.008  # [m]


class HeadCameraView:
    """The head camera rendered from a `SceneSnapshot` of `model` (image `size` = (height,
    width) px), with an MjData of its own: mj_kinematics and mj_camlight on the snapshot's
    qpos and mocap poses, then MuJoCo's renderer. Use it on one thread (its GL context)."""

    def __init__(self, model: mujoco.MjModel, size: tuple[int, int]) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.renderer = mujoco.Renderer(model, height=int(size[0]), width=int(size[1]))

    def render(self, snap, forces: np.ndarray | None = None) -> np.ndarray:
        """The head camera's image of `snap`; forces (2, 3) [N], world frame: an arrow at
        each palm (the environment's force on the hand, as the 3-D view draws it)."""
        d = self.data
        d.qpos[:] = snap.qpos
        if self.model.nmocap:
            d.mocap_pos[:] = snap.mocap_pos
            d.mocap_quat[:] = snap.mocap_quat
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)
        self.renderer.update_scene(d, camera=HEAD_CAMERA)
        if forces is not None:
            self._add_arrows(np.asarray(snap.palm_pos, dtype=float), np.asarray(forces, dtype=float))
        return self.renderer.render().copy()

    def _add_arrows(self, start: np.ndarray, forces: np.ndarray) -> None:
        scene = self.renderer.scene
        for h in range(2):
            f = forces[h]
            if not np.isfinite(f).all() or np.linalg.norm(f) < MIN_ARROW_FORCE or scene.ngeom >= scene.maxgeom:
                continue
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.zeros(9), _ARROW_RGBA)
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, _ARROW_WIDTH, start[h], start[h] + FORCE_SCALE * f)
            scene.ngeom += 1

    def close(self) -> None:
        self.renderer.close()


class CameraPanel:
    """The panel's widgets in `gui` (a viser GUI API) for `engine` (`TeleopEngine`)."""

    def __init__(self, gui, engine, *, rate: float = CAMERA_PANEL_RATE) -> None:
        self.engine = engine
        self.rate = float(rate)
        self._lock = threading.Lock()
        self._latest: np.ndarray | None = None
        self._frames = 0
        self._shown_key: object = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None
        h, w = engine.session.robot.camera_size
        self.show = gui.add_checkbox("Show head camera", False)
        self.image = gui.add_image(
            np.zeros((h, w, 3), dtype=np.uint8), label="head camera", format="jpeg", visible=False
        )
        self.draw_forces = gui.add_checkbox("Draw contact forces", True, visible=False)
        self.caption = gui.add_markdown("", visible=False)
        self.show.on_update(lambda _: self.set_shown(bool(self.show.value)))

    @property
    def shown(self) -> bool:
        return bool(self.show.value)

    @property
    def frames(self) -> int:
        """Live frames rendered so far."""
        return self._frames

    def set_shown(self, shown: bool) -> None:
        """Show the panel (its render thread runs) or hide it (the thread stops)."""
        if self.show.value != shown:
            self.show.value = shown
        self.image.visible = shown
        self.caption.visible = shown
        self.draw_forces.visible = shown
        if shown and (self._thread is None or not self._thread.is_alive()):
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="hmc-head-camera", daemon=True)
            self._thread.start()
        elif not shown:
            self.close()

    def close(self) -> None:
        """Stop the render thread (it closes its renderer)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        view: HeadCameraView | None = None
        try:
            while not self._stop.is_set():
                t0 = time.perf_counter()
                model = self.engine.sim.model
                if view is None or view.model is not model:  # a new scene
                    if view is not None:
                        view.close()
                    view = HeadCameraView(model, self.engine.session.robot.camera_size)
                image = view.render(self.engine.snapshot(), self._forces() if self.draw_forces.value else None)
                with self._lock:
                    self._latest = image
                    self._frames += 1
                self._stop.wait(max(0.0, 1.0 / self.rate - (time.perf_counter() - t0)))
        except Exception as exc:  # shown on the panel; the page keeps running
            self.error = f"head camera: {exc}"
        finally:
            if view is not None:
                view.close()

    def _forces(self) -> np.ndarray | None:
        """The latest tick's estimated force on each palm (2, 3) [N], world frame."""
        rec = self.engine.session.last
        if rec is None:
            return None
        rotation = quaternion_wxyz_to_matrix(rec.state.imu_quat)  # pelvis -> world
        return rec.palm_wrench_estimate[:, :3] @ rotation.T

    def frame(self) -> tuple[np.ndarray | None, str, object]:
        """The image the panel shows now (unscaled), its caption and a key that changes with
        it: the policy's last input in policy mode, else the latest live frame."""
        policy = self.engine.policy
        last = getattr(policy, "last_frame", None) if policy is not None else None
        if last is not None:
            return last, f"the policy's input for its last chunk ({last.shape[1]}x{last.shape[0]} px)", id(last)
        with self._lock:
            latest, n = self._latest, self._frames
        return latest, self.error or f"head camera, live ({self.rate:g} Hz)", n

    def update(self) -> bool:
        """Push a new frame to the page (from the render loop); True if it pushed one. A
        frame already shown is neither scaled nor sent again."""
        if not self.shown:
            return False
        image, caption, key = self.frame()
        if self.caption.content != caption:
            self.caption.content = caption
        if image is None or key == self._shown_key:
            return False
        self._shown_key = key
        scale = max(1, 240 // image.shape[0])  # the policy's small input, scaled up to be seen
        self.image.image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1) if scale > 1 else image
        return True
