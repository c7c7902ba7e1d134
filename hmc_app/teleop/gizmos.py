"""Hand and head transform gizmos: the stand-in for the VR headset.

Two 6-DoF gizmos set the palm targets (world frame; the engine maps them into the pelvis
frame). A rotation-only head gizmo, placed above the torso, steers the waist: its rotation
relative to the pelvis, R = Rz(yaw) Rx(roll) Ry(pitch) (the waist's joint order), gives
waist yaw, roll and pitch, clipped to the joint ranges. `snap()` puts all three back on the
robot's current palms and head (the page calls it on "snap gizmos to hands" and whenever
a first tab connects, so a reconnect resumes without a jump).
"""

from __future__ import annotations

import numpy as np
import viser
import viser.transforms as vtf

from hmc_app.geometry import rotation_x, rotation_y, rotation_z
from hmc_app.teleop.engine import TeleopEngine

__all__ = ["Gizmos", "waist_rpy_from_rotation", "rotation_from_waist_rpy"]

_HEAD_ABOVE_PELVIS = 0.55  # [m], in the pelvis frame (the G1's head sits about here)


def rotation_from_waist_rpy(rpy) -> np.ndarray:
    roll, pitch, yaw = rpy
    return rotation_z(yaw) @ rotation_x(roll) @ rotation_y(pitch)


def waist_rpy_from_rotation(r: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] with r = Rz(yaw) Rx(roll) Ry(pitch)."""
    roll = float(np.arcsin(np.clip(r[2, 1], -1.0, 1.0)))
    pitch = float(np.arctan2(-r[2, 0], r[2, 2]))
    yaw = float(np.arctan2(-r[0, 1], r[1, 1]))
    return np.array([roll, pitch, yaw])


def _wxyz(r: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(r).wxyz


class Gizmos:
    """The three gizmos on `server`, wired to `engine`'s operator state."""

    def __init__(self, server: viser.ViserServer, engine: TeleopEngine) -> None:
        self.engine = engine
        self._syncing = False
        self.hands = [
            server.scene.add_transform_controls(f"/gizmos/{side}_hand", scale=0.18, depth_test=False, opacity=0.9)
            for side in ("left", "right")
        ]
        self.head = server.scene.add_transform_controls(
            "/gizmos/head", scale=0.22, disable_axes=True, disable_sliders=True, depth_test=False, opacity=0.8
        )
        self.updates = 0  # gizmo events received (for the benchmark and tests)
        for h, handle in enumerate(self.hands):
            handle.on_update(lambda event, h=h: self._on_hand(h, getattr(event, "client_id", None)))
        self.head.on_update(lambda event: self._on_head(getattr(event, "client_id", None)))
        self.on_waist: list = []  # callbacks when the head gizmo changed the waist command
        self.on_input: list = []  # callbacks(client_id) on every gizmo event from a tab
        self.snap()

    def _input(self, client_id: int | None) -> None:
        if client_id is not None:
            for cb in self.on_input:
                cb(client_id)

    def _on_hand(self, h: int, client_id: int | None = None) -> None:
        if self._syncing:
            return
        self._input(client_id)
        if client_id is not None and self.engine.policy is not None:
            # Grabbing a hand while a policy drives takes over from where the robot is
            # (the gizmos snap to the hands); the operator's next moves drive it.
            self.engine.take_over("gizmo grabbed")
            return
        handle = self.hands[h]
        self.updates += 1
        self.engine.set_hand_target(h, np.asarray(handle.position), vtf.SO3(np.asarray(handle.wxyz)).as_matrix())

    def _on_head(self, client_id: int | None = None) -> None:
        if self._syncing:
            return
        self._input(client_id)
        snap = self.engine.snapshot()
        r_rel = snap.pelvis_rot.T @ vtf.SO3(np.asarray(self.head.wxyz)).as_matrix()
        self.engine.operator.set_whole_body(waist_rpy=waist_rpy_from_rotation(r_rel))
        for cb in self.on_waist:
            cb()

    def place_head(self) -> None:
        """Head gizmo to the waist command (after a slider moved the waist)."""
        snap = self.engine.snapshot()
        r = snap.pelvis_rot @ rotation_from_waist_rpy(self.engine.operator.waist_rpy)
        self._syncing = True
        try:
            self.head.position = snap.pelvis_pos + snap.pelvis_rot @ np.array([0.0, 0.0, _HEAD_ABOVE_PELVIS])
            self.head.wxyz = _wxyz(r)
        finally:
            self._syncing = False

    def snap(self) -> None:
        """Gizmos onto the operator's current targets (which `engine.snap_to_hands` set to the palms)."""
        pos, rot = self.engine.operator.hand_targets()
        self._syncing = True
        try:
            for h, handle in enumerate(self.hands):
                handle.position = pos[h]
                handle.wxyz = _wxyz(rot[h])
        finally:
            self._syncing = False
        self.place_head()

    def remove(self) -> None:
        for h in (*self.hands, self.head):
            h.remove()
