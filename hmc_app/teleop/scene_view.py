"""The 3D scene: MuJoCo geoms as viser primitives, posed from simulation snapshots.

Every body that carries visible geoms becomes a viser frame `/scene/body_<id>`; its geoms
are children with their fixed local pose (`geom_pos`, `geom_quat`), so one pose update per
body per frame moves the robot. Geometry and colour come from the compiled `MjModel`:
boxes, spheres, ellipsoids, capsules and cylinders (meshes of revolution along the geom's z
axis), planes (a large thin box plus a grid) and triangle meshes. Static bodies are posed
once. Geoms with alpha 0 or in group 3 and above are skipped (MuJoCo's hidden groups).

Also drawn here: the contact-force arrows at the palms (estimate in orange; the
simulator's ground truth in green when the toggle is on, labelled with the error) and, for
`wipe_table`, the marker cells recoloured as they are erased.
"""

from __future__ import annotations

import mujoco
import numpy as np
import viser

from hmc_app.control.force_estimator import WELL_CONDITIONED
from hmc_app.teleop.runner import SceneSnapshot

__all__ = ["SceneView", "revolution_mesh", "capsule_mesh", "cylinder_mesh", "FORCE_SCALE"]

#: Arrow length per newton [m/N].
FORCE_SCALE = 0.01
#: Smallest body motion the page is sent: 0.1 mm, or a quaternion component change of
#: 1e-4 (about 0.01 degree). Below what a 1-2 m view of the robot can show.
POSE_DEADBAND = 1e-4
_ESTIMATE_RGB = (255, 140, 0)
_TRUTH_RGB = (40, 200, 80)
_ERASED_RGB = (235, 235, 225)


def revolution_mesh(profile: list[tuple[float, float]], segments: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """A closed surface of revolution about z from (radius, z) rings ordered top to bottom."""
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    verts = np.array([[r * np.cos(a), r * np.sin(a), z] for r, z in profile for a in phi], dtype=np.float32)
    faces = []
    for i in range(len(profile) - 1):
        for j in range(segments):
            a, d = i * segments + j, i * segments + (j + 1) % segments
            b, c = a + segments, d + segments
            faces += [(a, b, c), (a, c, d)]
    return verts, np.array(faces, dtype=np.uint32)


def capsule_mesh(radius: float, half_length: float, rings: int = 6) -> tuple[np.ndarray, np.ndarray]:
    top = [(radius * np.sin(t), half_length + radius * np.cos(t)) for t in np.linspace(0, np.pi / 2, rings + 1)]
    bottom = [(radius * np.sin(t), -half_length + radius * np.cos(t)) for t in np.linspace(np.pi / 2, np.pi, rings + 1)]
    return revolution_mesh(top + bottom)


def cylinder_mesh(radius: float, half_length: float) -> tuple[np.ndarray, np.ndarray]:
    h = half_length
    return revolution_mesh([(0.0, h), (radius, h), (radius, h), (radius, -h), (radius, -h), (0.0, -h)], segments=24)


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * float(np.clip(c, 0, 1)))) for c in rgba[:3])
    return r, g, b


class SceneView:
    """Builds the scene for `model` on `server` and poses it from `SceneSnapshot`s."""

    def __init__(
        self,
        server: viser.ViserServer,
        model: mujoco.MjModel,
        snapshot: SceneSnapshot,
        *,
        root: str = "/scene",
        marker_geoms: np.ndarray | None = None,
        deadband: float = POSE_DEADBAND,
    ) -> None:
        self.server = server
        self.deadband = float(deadband)  # 0: every change is sent (a replay's exact poses)
        self.model = model
        self.root = root
        self.frames: dict[int, viser.FrameHandle] = {}
        self.dynamic: list[int] = []
        self.geom_handles: dict[int, viser.BoxHandle | viser.IcosphereHandle | viser.MeshHandle] = {}
        self._extra: list = []
        self._marker_geoms = np.asarray(marker_geoms) if marker_geoms is not None else np.zeros(0, int)
        self._marker_state = np.zeros(len(self._marker_geoms), bool)
        self._build(snapshot)
        self._dynamic_index = np.asarray(self.dynamic, dtype=int)
        self._sent_pos: np.ndarray | None = None  # (n, 3) the poses last sent, per moving body
        self._sent_quat: np.ndarray | None = None
        self.estimate_arrows = server.scene.add_arrows(
            f"{root}/force_estimate",
            np.zeros((2, 2, 3)),
            _ESTIMATE_RGB,
            shaft_radius=0.006,
            head_radius=0.014,
            head_length=0.03,
        )
        self.truth_arrows = server.scene.add_arrows(
            f"{root}/force_truth",
            np.zeros((2, 2, 3)),
            _TRUTH_RGB,
            shaft_radius=0.004,
            head_radius=0.011,
            head_length=0.025,
            visible=False,
        )
        self.labels = [server.scene.add_label(f"{root}/force_label_{h}", "", font_screen_scale=0.7) for h in range(2)]
        self.show_truth = False

    def _build(self, snap: SceneSnapshot) -> None:
        m = self.model
        s = self.server.scene
        s.set_up_direction("+z")
        for g in range(m.ngeom):
            if m.geom_rgba[g, 3] <= 0.0 or m.geom_group[g] >= 3:
                continue
            b = int(m.geom_bodyid[g])
            if b not in self.frames:
                self.frames[b] = s.add_frame(
                    f"{self.root}/body_{b}", show_axes=False, position=snap.body_pos[b], wxyz=snap.body_quat[b]
                )
                if m.body_weldid[b] != 0 or m.body_mocapid[b] >= 0:
                    self.dynamic.append(b)
            name = f"{self.root}/body_{b}/geom_{g}"
            rgb = _rgb(m.geom_rgba[g])
            alpha = float(m.geom_rgba[g, 3])
            opacity = None if alpha >= 1.0 else alpha
            size = m.geom_size[g]
            pose = dict(position=m.geom_pos[g].copy(), wxyz=m.geom_quat[g].copy())
            t = m.geom_type[g]
            if t == mujoco.mjtGeom.mjGEOM_BOX:
                h = s.add_box(name, rgb, 2 * size, opacity=opacity, **pose)
            elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
                h = s.add_icosphere(name, float(size[0]), rgb, opacity=opacity, **pose)
            elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
                h = s.add_icosphere(
                    name, 1.0, rgb, scale=(float(size[0]), float(size[1]), float(size[2])), opacity=opacity, **pose
                )
            elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
                v, f = capsule_mesh(float(size[0]), float(size[1]))
                h = s.add_mesh_simple(name, v, f, color=rgb, opacity=opacity, **pose)
            elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
                v, f = cylinder_mesh(float(size[0]), float(size[1]))
                h = s.add_mesh_simple(name, v, f, color=rgb, opacity=opacity, flat_shading=True, **pose)
            elif t == mujoco.mjtGeom.mjGEOM_PLANE:
                half = [float(size[0]) or 5.0, float(size[1]) or 5.0]
                h = s.add_box(
                    name,
                    rgb,
                    (2 * half[0], 2 * half[1], 0.002),
                    position=m.geom_pos[g] - [0, 0, 0.001],
                    wxyz=m.geom_quat[g].copy(),
                )
                self._extra.append(
                    s.add_grid(
                        f"{self.root}/grid_{g}",
                        width=2 * half[0],
                        height=2 * half[1],
                        cell_size=0.5,
                        section_size=1.0,
                        position=(0, 0, 0.001),
                    )
                )
            elif t == mujoco.mjtGeom.mjGEOM_MESH:
                mid = int(m.geom_dataid[g])
                va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
                fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
                h = s.add_mesh_simple(
                    name,
                    m.mesh_vert[va : va + vn].astype(np.float32),
                    m.mesh_face[fa : fa + fn].astype(np.uint32),
                    color=rgb,
                    opacity=opacity,
                    **pose,
                )
            else:
                continue
            self.geom_handles[g] = h

    # -- per frame -----------------------------------------------------------------------------
    def update(self, snap: SceneSnapshot) -> None:
        """Pose the moving bodies. A body is sent only when it moved more than the
        deadband (`POSE_DEADBAND` by default; a position component [m], or a quaternion component: about half
        the rotation angle [rad]) since it was last sent, decided for all bodies in one array comparison: a
        balancing robot's bodies move by micrometres most frames, and every pose a viser
        handle is given costs a validation and a message (Python time the simulation
        thread waits for)."""
        dyn = self._dynamic_index
        if not len(dyn):
            return
        pos, quat = snap.body_pos[dyn], snap.body_quat[dyn]
        if self._sent_pos is None or self._sent_quat is None:
            moved = np.ones(len(dyn), dtype=bool)
        else:
            dq = np.minimum(  # q and -q are one rotation
                np.abs(quat - self._sent_quat).max(axis=1), np.abs(quat + self._sent_quat).max(axis=1)
            )
            moved = (np.abs(pos - self._sent_pos).max(axis=1) > self.deadband) | (dq > self.deadband)
        for i in np.flatnonzero(moved):
            f = self.frames[int(dyn[i])]
            f.position = pos[i]
            f.wxyz = quat[i]
        if self._sent_pos is None or self._sent_quat is None:
            self._sent_pos, self._sent_quat = pos.copy(), quat.copy()
        else:
            self._sent_pos[moved] = pos[moved]
            self._sent_quat[moved] = quat[moved]

    def update_markers(self, erased: np.ndarray | None) -> None:
        if erased is None or not len(self._marker_geoms):
            return
        changed = np.flatnonzero(erased != self._marker_state)
        for i in changed:
            h = self.geom_handles.get(int(self._marker_geoms[i]))
            if h is not None:
                h.color = _ERASED_RGB if erased[i] else _rgb(self.model.geom_rgba[self._marker_geoms[i]])
        self._marker_state = erased.copy()

    def update_forces(
        self,
        snap: SceneSnapshot,
        force_estimate_world: np.ndarray,
        force_truth_world: np.ndarray,
        conditioning: np.ndarray | None = None,
    ) -> None:
        """Arrows at the palms: forces (2, 3) [N] in the world frame, the environment's force on
        each hand. conditioning (2,): `MetaController.palm_wrench_conditioning`; below
        `WELL_CONDITIONED` the label says the estimate is unreliable instead of showing a
        confident number."""
        start = snap.palm_pos
        self.estimate_arrows.points = np.stack([start, start + FORCE_SCALE * force_estimate_world], axis=1).astype(
            np.float32
        )
        self.truth_arrows.visible = self.show_truth
        if self.show_truth:
            self.truth_arrows.points = np.stack([start, start + FORCE_SCALE * force_truth_world], axis=1).astype(
                np.float32
            )
        for h in range(2):
            est = float(np.linalg.norm(force_estimate_world[h]))
            text = f"{est:.1f} N"
            if conditioning is not None and conditioning[h] < WELL_CONDITIONED:
                text = f"~{est:.0f} N? unreliable: arm near singular (sigma {conditioning[h]:.3f})"
            if self.show_truth:
                err = float(np.linalg.norm(force_estimate_world[h] - force_truth_world[h]))
                text += f" | true {np.linalg.norm(force_truth_world[h]):.1f} N, err {err:.1f} N"
            lbl = self.labels[h]
            lbl.position = start[h] + np.array([0.0, 0.0, 0.06])
            if lbl.text != text:
                lbl.text = text

    def remove(self) -> None:
        for f in self.frames.values():
            f.remove()
        for h in (self.estimate_arrows, self.truth_arrows, *self.labels, *self._extra):
            h.remove()
