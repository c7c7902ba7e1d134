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
        # Scene-node name -> (what it looks like, its handles): what `rebuild` keeps.
        self._nodes: dict[str, tuple[tuple, list]] = {}
        self._start(snapshot, marker_geoms, {})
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

    def rebuild(
        self, model: mujoco.MjModel, snapshot: SceneSnapshot, *, marker_geoms: np.ndarray | None = None
    ) -> None:
        """Show a new scene (a reset or another task) on the same server. A geom whose node
        name and look (type, size, colour, local pose, mesh) are unchanged keeps its handle,
        so a reset re-sends only what changed (the task's objects), not the robot's meshes;
        every body frame is re-posed from `snapshot`, the rest removed or added."""
        old, self._nodes = self._nodes, {}
        self.model = model
        self.frames, self.dynamic, self.geom_handles = {}, [], {}
        self._start(snapshot, marker_geoms, old)
        _drop(old)
        for g in self._marker_geoms:  # a kept marker may still show the last scene's erasing
            h = self.geom_handles.get(int(g))
            if h is not None:
                h.color = _rgb(model.geom_rgba[g])

    def _start(self, snap: SceneSnapshot, marker_geoms, reuse: dict[str, tuple[tuple, list]]) -> None:
        self._marker_geoms = np.asarray(marker_geoms) if marker_geoms is not None else np.zeros(0, int)
        self._marker_state = np.zeros(len(self._marker_geoms), bool)
        self._build(snap, reuse)
        self._dynamic_index = np.asarray(self.dynamic, dtype=int)
        self._sent_pos: np.ndarray | None = None  # (n, 3) the poses last sent, per moving body
        self._sent_quat: np.ndarray | None = None

    def _frame(self, b: int, snap: SceneSnapshot, reuse: dict[str, tuple[tuple, list]]) -> None:
        m = self.model
        name = f"{self.root}/body_{b}"
        kept = reuse.pop(name, None)
        if kept is not None:
            frame = kept[1][0]
            frame.position, frame.wxyz = snap.body_pos[b], snap.body_quat[b]
        else:
            frame = self.server.scene.add_frame(
                name, show_axes=False, position=snap.body_pos[b], wxyz=snap.body_quat[b]
            )
        self.frames[b] = frame
        self._nodes[name] = ((), [frame])
        if m.body_weldid[b] != 0 or m.body_mocapid[b] >= 0:
            self.dynamic.append(b)

    def _look(self, g: int) -> tuple:
        """What geom `g` looks like: type, size, colour, local pose and, for a mesh, its data."""
        m = self.model
        look = (
            int(m.geom_type[g]),
            *np.round(m.geom_size[g], 6),
            *np.round(m.geom_rgba[g], 4),
            *np.round(m.geom_pos[g], 6),
            *np.round(m.geom_quat[g], 6),
        )
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = int(m.geom_dataid[g])
            va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
            look += (hash(m.mesh_vert[va : va + vn].tobytes()), hash(m.mesh_face[fa : fa + fn].tobytes()))
        return look

    def _build(self, snap: SceneSnapshot, reuse: dict[str, tuple[tuple, list]]) -> None:
        m = self.model
        s = self.server.scene
        s.set_up_direction("+z")
        for g in range(m.ngeom):
            if m.geom_rgba[g, 3] <= 0.0 or m.geom_group[g] >= 3:
                continue
            b = int(m.geom_bodyid[g])
            if b not in self.frames:
                self._frame(b, snap, reuse)
            name = f"{self.root}/body_{b}/geom_{g}"
            look = self._look(g)
            kept = reuse.get(name)
            if kept is not None and kept[0] == look:
                del reuse[name]
                self._nodes[name] = kept
                self.geom_handles[g] = kept[1][0]
                continue
            if kept is not None:  # the same node with another look: replaced (removed before the
                for old_handle in reuse.pop(name)[1]:  # new one is added under its name)
                    old_handle.remove()
            extra: list = []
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
                extra.append(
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
            self._nodes[name] = (look, [h, *extra])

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
        self_contact: np.ndarray | None = None,
    ) -> None:
        """Arrows at the palms: forces (2, 3) [N] in the world frame, the environment's force on
        each hand. conditioning (2,): `MetaController.palm_wrench_conditioning`; below
        `WELL_CONDITIONED` the label says the estimate is unreliable instead of showing a
        confident number; self_contact (2,) bools (`SelfContactCheck.touching`): that arm
        touches the robot itself, a second contact the estimate cannot separate, and the
        label says so too."""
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
            if self_contact is not None and self_contact[h]:
                text = f"~{est:.0f} N? unreliable: the arm touches the body"
            elif conditioning is not None and conditioning[h] < WELL_CONDITIONED:
                text = f"~{est:.0f} N? unreliable: arm near singular (sigma {conditioning[h]:.3f})"
            if self.show_truth:
                err = float(np.linalg.norm(force_estimate_world[h] - force_truth_world[h]))
                text += f" | true {np.linalg.norm(force_truth_world[h]):.1f} N, err {err:.1f} N"
            lbl = self.labels[h]
            lbl.position = start[h] + np.array([0.0, 0.0, 0.06])
            if lbl.text != text:
                lbl.text = text

    def remove(self) -> None:
        _drop(self._nodes)
        self._nodes = {}
        for h in (self.estimate_arrows, self.truth_arrows, *self.labels):
            h.remove()


def _drop(nodes: dict[str, tuple[tuple, list]]) -> None:
    """Remove the nodes' handles: the geoms (and their grids) first, then the body frames
    (look ``()``), so that no child is left behind on a tab that joins later."""
    for look, handles in nodes.values():
        if look:
            for h in handles:
                h.remove()
    for look, handles in nodes.values():
        if not look:
            for h in handles:
                h.remove()
