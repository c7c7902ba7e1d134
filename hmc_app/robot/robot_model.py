"""The robot-side model the controllers use: pinocchio, built from the same description.

`RobotModel` holds the upper body (waist and both arms, 17 joints) of a compiled G1
`MjModel` as a pinocchio model rooted at the pelvis. The pelvis is the model's fixed
base: a real G1 knows its joint angles and its IMU orientation, not its world position,
so everything here is expressed in the pelvis frame and gravity is rotated into that frame
from the IMU quaternion. Legs do not enter the upper body's dynamics while the pelvis is
held by the whole-body controller, so they are left out.

Built from the compiled `MjModel` (bodies, joint axes, inertias, armature, sites), it works
for the project's own G1 and for a user's `--robot-xml` alike.

`RobotModel.kinematic_tree()` hands the same model out as plain arrays (`KinematicTree`:
parents, joint placements and axes, body inertias, armature, frame placements), for code
that evaluates it in its own compiled loop (the meta-controller's tick,
`hmc_app.control.rigid_body`) instead of through pinocchio's Python bindings.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from hmc_app.errors import RobotDescriptionError
from hmc_app.geometry import quaternion_wxyz_to_matrix
from hmc_app.robot.g1_constants import PALM_SITES, UPPER_BODY_JOINTS

__all__ = ["RobotModel", "KinematicTree", "GRAVITY"]

GRAVITY = 9.81


def _body_se3(model: mujoco.MjModel, body: int) -> pin.SE3:
    return pin.SE3(quaternion_wxyz_to_matrix(model.body_quat[body]), model.body_pos[body].copy())


@dataclass(frozen=True)
class KinematicTree:
    """The upper body as arrays, joints in `RobotModel.joints` order (index i is velocity i).

    parent (n,): index of the parent joint, -1 for a joint on the pelvis (parent[i] < i).
    joint_rotation (n, 3, 3), joint_translation (n, 3): placement of joint i in its parent
    joint's frame (the pelvis frame for parent -1) at q_i = 0; the joint then rotates by
    q_i about axis (n, 3) (unit, in its own frame).
    mass (n,) [kg], lever (n, 3) [m] (centre of mass), inertia (n, 3, 3) [kg m^2] (about the
    centre of mass): all bodies moved by joint i and no other joint, in joint i's frame.
    armature (n,) [kg m^2]: rotor inertia added to the diagonal of M.
    frame_joint (k,), frame_rotation (k, 3, 3), frame_translation (k, 3): the requested
    frames, each on a joint, and their placement in its frame.
    """

    parent: np.ndarray
    joint_rotation: np.ndarray
    joint_translation: np.ndarray
    axis: np.ndarray
    mass: np.ndarray
    lever: np.ndarray
    inertia: np.ndarray
    armature: np.ndarray
    frame_joint: np.ndarray
    frame_rotation: np.ndarray
    frame_translation: np.ndarray


class RobotModel:
    """Kinematics and dynamics of the G1's upper body in the pelvis frame.

    Joint vectors `q`, `dq` are in `joints` order (default `UPPER_BODY_JOINTS`), in [rad]
    and [rad/s]. Call `update(q, dq, imu_quat)` for a state; the accessors then return
    cached results for it. (The meta-controller's tick does not go through `update`: it
    evaluates `kinematic_tree()` in its own compiled pass, checked against these accessors.)
    """

    def __init__(
        self,
        mj_model: mujoco.MjModel,
        *,
        joints: tuple[str, ...] = UPPER_BODY_JOINTS,
        root_body: str = "pelvis",
        frames: tuple[str, ...] = PALM_SITES,
    ) -> None:
        self.joints = tuple(joints)
        self.model = self._build(mj_model, root_body, frames)
        self.data = self.model.createData()
        self._frame_ids = {name: self.model.getFrameId(name) for name in frames}
        self.nq = self.model.nq
        self._q = np.zeros(self.nq)
        self._dq = np.zeros(self.nq)
        # Whether this pinocchio fills all of M in computeAllTerms (older ones fill only the
        # upper triangle); checked once so the per-tick path need not symmetrise.
        self.update(np.linspace(-0.3, 0.3, self.nq), np.zeros(self.nq))
        m = self.data.M
        self._full_mass = bool(np.array_equal(m, m.T) and np.abs(np.tril(m, -1)).max() > 0)
        self.update(self._q, self._dq)

    def _build(self, mj: mujoco.MjModel, root_body: str, frames: tuple[str, ...]) -> pin.Model:
        root = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, root_body)
        if root < 0:
            raise RobotDescriptionError(f"robot description has no body named {root_body!r}")
        joint_of_body: dict[int, int] = {}
        for name in self.joints:
            jid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0:
                raise RobotDescriptionError(f"robot description has no joint named {name!r}")
            joint_of_body[int(mj.jnt_bodyid[jid])] = jid

        model = pin.Model()
        model.name = "g1_upper_body"
        # Each MuJoCo body maps to (pinocchio parent joint, placement of the body in that joint's frame).
        where: dict[int, tuple[int, pin.SE3]] = {root: (0, pin.SE3.Identity())}
        armature: list[float] = []
        lower: list[float] = []
        upper: list[float] = []
        for body in range(root + 1, mj.nbody):
            parent = int(mj.body_parentid[body])
            if parent not in where:
                continue
            pj, parent_in_joint = where[parent]
            body_in_joint = parent_in_joint * _body_se3(mj, body)
            if body in joint_of_body:
                jid = joint_of_body[body]
                if mj.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise RobotDescriptionError(f"joint {mj.joint(jid).name!r} is not a hinge")
                offset = pin.SE3(np.eye(3), mj.jnt_pos[jid].copy())
                placement = body_in_joint * offset
                pj = model.addJoint(
                    pj, pin.JointModelRevoluteUnaligned(mj.jnt_axis[jid].copy()), placement, mj.joint(jid).name
                )
                armature.append(float(mj.dof_armature[mj.jnt_dofadr[jid]]))
                limited = bool(mj.jnt_limited[jid])
                lower.append(float(mj.jnt_range[jid, 0]) if limited else -np.inf)
                upper.append(float(mj.jnt_range[jid, 1]) if limited else np.inf)
                body_in_joint = offset.inverse()
            elif mj.body_jntnum[body] > 0:
                continue  # a leg or another joint we do not model: its subtree is left out
            inertia = pin.Inertia(
                float(mj.body_mass[body]),
                mj.body_ipos[body].copy(),
                quaternion_wxyz_to_matrix(mj.body_iquat[body])
                @ np.diag(mj.body_inertia[body])
                @ quaternion_wxyz_to_matrix(mj.body_iquat[body]).T,
            )
            model.appendBodyToJoint(pj, inertia, body_in_joint)
            model.addFrame(pin.Frame(mj.body(body).name, pj, 0, body_in_joint, pin.FrameType.BODY))
            where[body] = (pj, body_in_joint)
        for name in frames:
            sid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_SITE, name)
            if sid < 0:
                raise RobotDescriptionError(f"robot description has no site named {name!r}")
            body = int(mj.site_bodyid[sid])
            if body not in where:
                raise RobotDescriptionError(f"site {name!r} is not on the upper body")
            pj, body_in_joint = where[body]
            site = pin.SE3(quaternion_wxyz_to_matrix(mj.site_quat[sid]), mj.site_pos[sid].copy())
            model.addFrame(pin.Frame(name, pj, 0, body_in_joint * site, pin.FrameType.OP_FRAME))
        order = [model.names[i] for i in range(1, model.njoints)]
        if order != list(self.joints):
            raise RobotDescriptionError(f"upper-body joints are not in the expected tree order: {order}")
        model.armature = np.array(armature)
        model.lowerPositionLimit = np.array(lower)
        model.upperPositionLimit = np.array(upper)
        return model

    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """The joints' lower and upper position limits [rad] (copies; -inf / inf for a joint
        the description leaves unlimited)."""
        return np.array(self.model.lowerPositionLimit, dtype=float), np.array(
            self.model.upperPositionLimit, dtype=float
        )

    def kinematic_tree(self, frames: tuple[str, ...] = PALM_SITES) -> KinematicTree:
        """The model as `KinematicTree` arrays (copies), with `frames` as its frames."""
        m = self.model
        n = m.njoints - 1
        parent = np.empty(n, dtype=np.int64)
        rot, trans, axis = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
        mass, lever, inertia = np.empty(n), np.empty((n, 3)), np.empty((n, 3, 3))
        for i in range(1, m.njoints):
            joint = m.joints[i]
            if joint.shortname() != "JointModelRevoluteUnaligned" or joint.idx_v != i - 1:
                raise RobotDescriptionError(f"joint {m.names[i]!r}: only hinges in tree order are supported")
            parent[i - 1] = m.parents[i] - 1
            rot[i - 1] = m.jointPlacements[i].rotation
            trans[i - 1] = m.jointPlacements[i].translation
            axis[i - 1] = joint.extract().axis
            mass[i - 1] = m.inertias[i].mass
            lever[i - 1] = m.inertias[i].lever
            inertia[i - 1] = m.inertias[i].inertia
        ids = [m.getFrameId(name) for name in frames]
        if any(fid >= m.nframes for fid in ids):
            raise RobotDescriptionError(f"the robot-side model lacks one of the frames {frames}")
        frame_joint = np.array([m.frames[f].parentJoint - 1 for f in ids], dtype=np.int64)
        if (frame_joint < 0).any():
            raise RobotDescriptionError(f"frames {frames} must lie on a moving body")
        return KinematicTree(
            parent,
            rot,
            trans,
            axis,
            mass,
            lever,
            inertia,
            np.array(m.armature, dtype=float),
            frame_joint,
            np.array([m.frames[f].placement.rotation for f in ids]),
            np.array([m.frames[f].placement.translation for f in ids]),
        )

    # -- state ------------------------------------------------------------------------
    def update(self, q: np.ndarray, dq: np.ndarray, imu_quat: np.ndarray | None = None) -> None:
        """Set the state: joint angles [rad], velocities [rad/s], and the pelvis orientation
        (w, x, y, z) from the IMU, which sets the direction of gravity in the pelvis frame."""
        self._q = np.asarray(q, dtype=float)
        self._dq = np.asarray(dq, dtype=float)
        r = np.eye(3)
        if imu_quat is not None:
            # MuJoCo's own conversion, unnormalized as the compiled tick's gravity_in_pelvis.
            m = np.zeros(9)
            mujoco.mju_quat2Mat(m, np.asarray(imu_quat, dtype=float))
            r = m.reshape(3, 3)
        self.model.gravity.linear = r.T @ np.array([0.0, 0.0, -GRAVITY])
        # Kinematics and joint Jacobians, the mass matrix and gravity now; Coriolis on demand
        # (computeAllTerms would add centroidal terms too).
        pin.computeJointJacobians(self.model, self.data, self._q)
        pin.crba(self.model, self.data, self._q)
        pin.updateFramePlacements(self.model, self.data)
        self._gravity = pin.computeGeneralizedGravity(self.model, self.data, self._q).copy()
        self._mass = None
        self._coriolis = None

    # -- dynamics ---------------------------------------------------------------------
    def gravity_torques(self) -> np.ndarray:
        """tau_g(q) in [N m]: the joint torques that hold the upper body still against gravity
        (cached per `update`; do not modify the returned array)."""
        return self._gravity

    def field_torques(self, field: np.ndarray) -> np.ndarray:
        """The joint torques [N m] that hold the upper body still in the uniform acceleration
        field `field` [m/s^2, pelvis frame] instead of gravity: the apparent gravity g - a in a
        pelvis accelerating at a, which is minus the accelerometer's specific force."""
        saved = self.model.gravity.linear.copy()
        self.model.gravity.linear = np.asarray(field, dtype=float)
        try:
            return pin.computeGeneralizedGravity(self.model, self.data, self._q).copy()
        finally:
            self.model.gravity.linear = saved

    def mass_matrix(self) -> np.ndarray:
        """Joint-space inertia M(q) in [kg m^2], armature included (symmetric)."""
        if self._mass is None:
            m = self.data.M
            if self._full_mass:
                self._mass = m.copy()
            else:
                self._mass = np.triu(m)
                self._mass += np.triu(m, 1).T
        return self._mass

    def coriolis_matrix(self) -> np.ndarray:
        """C(q, dq) with C dq the Coriolis and centrifugal torques and M' = C + C^T, [N m s]."""
        if self._coriolis is None:
            self._coriolis = pin.computeCoriolisMatrix(self.model, self.data, self._q, self._dq).copy()
        return self._coriolis

    # -- frames -----------------------------------------------------------------------
    def frame_pose(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """(position [m], rotation matrix) of a frame (e.g. a palm site) in the pelvis frame."""
        oMf = self.data.oMf[self._frame_ids[frame]]
        return oMf.translation.copy(), oMf.rotation.copy()

    def frame_pose_view(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """As `frame_pose`, without copies (valid until the next `update`)."""
        oMf = self.data.oMf[self._frame_ids[frame]]
        return oMf.translation, oMf.rotation

    def frame_jacobian(self, frame: str) -> np.ndarray:
        """6 x nq Jacobian of a frame, rows (linear [m/rad], angular [1]) in pelvis axes,
        at the frame's origin."""
        return pin.getFrameJacobian(
            self.model, self.data, self._frame_ids[frame], pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        ).copy()
