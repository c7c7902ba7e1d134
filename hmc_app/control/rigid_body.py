"""The rigid-body terms of one control tick, in one compiled O(n) pass over the upper body.

What the controller needs from the robot-side model each tick is not M, C and g as
matrices but a few vectors: the palm poses and Jacobians, the gravity torque g(q), the
generalized momentum p = M(q) dq and C(q, dq)^T dq (the momentum observer's terms). All of
them follow from one forward pass over the kinematic tree (`RobotModel.kinematic_tree()`,
the same pinocchio model, as arrays) and one backward pass of subtree sums, some 2 us for
the 17 joints where pinocchio's Python calls for M, C and g and the palm frames cost ~15 us.
tests/test_control.py checks every output against pinocchio (`RobotModel`) to round-off.

Notation: everything is in the pelvis frame ("world" below). Joint i has the world axis
a_i through the point o_i; its motion subspace, as a spatial velocity taken at the world
origin (linear, angular), is S_i = (o_i x a_i, a_i). A body's velocity is
v_b = sum_{j supporting b} S_j dq_j, and its spatial momentum at the origin is
h_b = (L, K) with L = m (v_lin + w x c) and K = I_c w + c x L (c the centre of mass, I_c
the inertia about it). Pairing a motion S with a force f = (f_lin, f_ang):
S . f = a . (f_ang - o x f_lin), the moment of f about the joint axis.

* Generalized momentum: p_i = S_i . H_i + armature_i dq_i, with H_i = sum of h_b over the
  subtree of joint i (since M dq = sum_b J_b^T I_b v_b).
* C^T dq: for any C with C dq the Coriolis/centrifugal torque and dM/dt = C + C^T, C^T dq
  = dM/dt dq - C dq, which Lagrange's equations identify as dT/dq (T the kinetic energy).
  Moving q_i moves joint i's subtree rigidly; the kinetic energy is invariant under a rigid
  motion of both velocities and inertias, so only the velocity v_par(i) of joint i's parent
  body, which the subtree does not carry along, enters:
  (C^T dq)_i = dT/dq_i = -S_i . (v_par(i) x* H_i), with (v, w) x* (f, n) = (w x f, w x n + v x f).
  For a joint on the pelvis, v_par is the pelvis's own velocity: zero on a fixed base.
* Gravity: g_i = -a_i . ((sum_b m_b c_b - m_i o_i) x g) over the subtree, m_i its mass and
  g the gravity vector in the pelvis frame: the torque that holds the subtree against its
  weight.
* Frame Jacobian (pinocchio's LOCAL_WORLD_ALIGNED at the frame origin f): the column of a
  supporting joint is (a_j x (f - o_j), a_j), zero otherwise.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from hmc_app.robot.robot_model import GRAVITY, KinematicTree

__all__ = [
    "RigidBodyTerms",
    "rigid_body_terms",
    "frame_pose_jacobian",
    "frame_jacobian_columns",
    "gravity_in_pelvis",
    "gravity_torque",
    "frame_support",
]


def frame_support(tree: KinematicTree, columns: np.ndarray) -> np.ndarray:
    """(k, len(columns)) 1.0 where joint columns[c] supports frame k (moves it), else 0.0."""
    out = np.zeros((len(tree.frame_joint), columns.shape[-1]))
    for k, j in enumerate(tree.frame_joint):
        chain = set()
        while j >= 0:
            chain.add(int(j))
            j = tree.parent[j]
        cols = columns[k] if columns.ndim == 2 else columns
        out[k] = [1.0 if int(c) in chain else 0.0 for c in cols]
    return out


class RigidBodyTerms:
    """Work and output arrays of `rigid_body_terms` for one tree: rotation (n, 3, 3),
    origin (n, 3), world_axis (n, 3) per joint; velocity, momentum (n, 6) (spatial, at the
    pelvis origin; momentum as subtree sums); mass_moment (n, 3) (sum of m c), subtree_mass
    (n,) (subtree sums);
    outputs gravity, momentum_gen (p = M dq), coriolis_t_dq (C^T dq) (n,), gravity_vector (3,)."""

    def __init__(self, tree: KinematicTree) -> None:
        n = tree.parent.shape[0]
        self.rotation = np.zeros((n, 3, 3))
        self.origin = np.zeros((n, 3))
        self.world_axis = np.zeros((n, 3))
        self.velocity = np.zeros((n, 6))
        self.momentum = np.zeros((n, 6))
        self.mass_moment = np.zeros((n, 3))
        self.subtree_mass = np.zeros(n)
        self.gravity = np.zeros(n)
        self.momentum_gen = np.zeros(n)
        self.coriolis_t_dq = np.zeros(n)
        self.gravity_vector = np.zeros(3)

    def compute(self, tree: KinematicTree, q: np.ndarray, dq: np.ndarray, root_w: np.ndarray | None = None) -> None:
        """`rigid_body_terms` of `tree` into these arrays, for gravity `gravity_vector` (set it
        first) and the pelvis turning at `root_w` [rad/s] (default: a fixed pelvis)."""
        rigid_body_terms(
            tree.parent,
            tree.joint_rotation,
            tree.joint_translation,
            tree.axis,
            tree.mass,
            tree.lever,
            tree.inertia,
            tree.armature,
            np.ascontiguousarray(q, dtype=float),
            np.ascontiguousarray(dq, dtype=float),
            self.gravity_vector,
            np.zeros(3) if root_w is None else np.ascontiguousarray(root_w, dtype=float),
            self.rotation,
            self.origin,
            self.world_axis,
            self.velocity,
            self.momentum,
            self.mass_moment,
            self.subtree_mass,
            self.gravity,
            self.momentum_gen,
            self.coriolis_t_dq,
        )


@njit(cache=True)
def gravity_in_pelvis(quat, out):
    """out = R^T (0, 0, -GRAVITY), R the pelvis rotation of the IMU quaternion (w, x, y, z),
    as MuJoCo's mju_quat2Mat builds it (the third row of R, scaled)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    if w == 1.0 and x == 0.0 and y == 0.0 and z == 0.0:
        out[0] = 0.0
        out[1] = 0.0
        out[2] = -GRAVITY
        return
    out[0] = -GRAVITY * (2.0 * (x * z - w * y))
    out[1] = -GRAVITY * (2.0 * (y * z + w * x))
    out[2] = -GRAVITY * (w * w - x * x - y * y + z * z)


@njit(cache=True)
def _cross_into(a0, a1, a2, b0, b1, b2, out, k):
    out[k] = a1 * b2 - a2 * b1
    out[k + 1] = a2 * b0 - a0 * b2
    out[k + 2] = a0 * b1 - a1 * b0


@njit(cache=True)
def rigid_body_terms(
    parent,
    joint_rotation,
    joint_translation,
    axis,
    mass,
    lever,
    inertia,
    armature,
    q,
    dq,
    gvec,
    root_w,
    rotation,
    origin,
    world_axis,
    velocity,
    momentum,
    mass_moment,
    subtree_mass,
    gravity,
    momentum_gen,
    coriolis_t_dq,
):
    """Fill the per-joint kinematics and the outputs gravity (g), momentum_gen (M dq) and
    coriolis_t_dq (C^T dq) for joint angles q, velocities dq and gravity vector gvec (pelvis
    frame). Arrays as in `RigidBodyTerms` / `KinematicTree`.

    root_w [rad/s, pelvis frame] is the pelvis's own angular velocity (the IMU's gyro): the
    root then moves with the spatial velocity (0, root_w) at its origin, every body velocity
    carries it, and momentum_gen and coriolis_t_dq are the joint rows of the floating-base
    terms (the momentum observer's, with the pelvis's linear acceleration taken as part of
    gvec). Zero gives the fixed-base terms; gravity and the frame terms do not depend on it."""
    n = q.shape[0]
    r0 = np.empty((3, 3))
    rq = np.empty((3, 3))
    cw = np.empty(3)
    tmp = np.empty(3)
    iw = np.empty(3)
    for i in range(n):
        pa = parent[i]
        # Joint frame at q_i = 0: r0 = R_parent X_rot, origin = o_parent + R_parent X_trans.
        if pa >= 0:
            for a in range(3):
                s = origin[pa, a]
                for b in range(3):
                    s += rotation[pa, a, b] * joint_translation[i, b]
                    r0[a, b] = (
                        rotation[pa, a, 0] * joint_rotation[i, 0, b]
                        + rotation[pa, a, 1] * joint_rotation[i, 1, b]
                        + rotation[pa, a, 2] * joint_rotation[i, 2, b]
                    )
                origin[i, a] = s
        else:
            for a in range(3):
                origin[i, a] = joint_translation[i, a]
                for b in range(3):
                    r0[a, b] = joint_rotation[i, a, b]
        # Rotation by q_i about the unit axis u (Rodrigues), then R_i = r0 Rot(u, q_i).
        u0, u1, u2 = axis[i, 0], axis[i, 1], axis[i, 2]
        cq, sq = np.cos(q[i]), np.sin(q[i])
        t = 1.0 - cq
        rq[0, 0] = cq + t * u0 * u0
        rq[0, 1] = t * u0 * u1 - sq * u2
        rq[0, 2] = t * u0 * u2 + sq * u1
        rq[1, 0] = t * u0 * u1 + sq * u2
        rq[1, 1] = cq + t * u1 * u1
        rq[1, 2] = t * u1 * u2 - sq * u0
        rq[2, 0] = t * u0 * u2 - sq * u1
        rq[2, 1] = t * u1 * u2 + sq * u0
        rq[2, 2] = cq + t * u2 * u2
        for a in range(3):
            world_axis[i, a] = r0[a, 0] * u0 + r0[a, 1] * u1 + r0[a, 2] * u2
            for b in range(3):
                rotation[i, a, b] = r0[a, 0] * rq[0, b] + r0[a, 1] * rq[1, b] + r0[a, 2] * rq[2, b]
        # Spatial velocity at the origin: the parent's plus S_i dq_i, S_i = (o x a, a).
        ax0, ax1, ax2 = world_axis[i, 0], world_axis[i, 1], world_axis[i, 2]
        _cross_into(origin[i, 0], origin[i, 1], origin[i, 2], ax0, ax1, ax2, tmp, 0)
        for a in range(3):
            velocity[i, a] = tmp[a] * dq[i] + (velocity[pa, a] if pa >= 0 else 0.0)
            velocity[i, 3 + a] = world_axis[i, a] * dq[i] + (velocity[pa, 3 + a] if pa >= 0 else root_w[a])
        # Joint i's bodies: centre of mass c, momentum at the origin L = m (v + w x c),
        # K = R I R^T w + c x L.
        m = mass[i]
        for a in range(3):
            cw[a] = (
                origin[i, a]
                + rotation[i, a, 0] * lever[i, 0]
                + rotation[i, a, 1] * lever[i, 1]
                + rotation[i, a, 2] * lever[i, 2]
            )
            mass_moment[i, a] = m * cw[a]
        subtree_mass[i] = m
        w0, w1, w2 = velocity[i, 3], velocity[i, 4], velocity[i, 5]
        _cross_into(w0, w1, w2, cw[0], cw[1], cw[2], tmp, 0)
        l0 = m * (velocity[i, 0] + tmp[0])
        l1 = m * (velocity[i, 1] + tmp[1])
        l2 = m * (velocity[i, 2] + tmp[2])
        momentum[i, 0], momentum[i, 1], momentum[i, 2] = l0, l1, l2
        for a in range(3):  # R^T w
            tmp[a] = rotation[i, 0, a] * w0 + rotation[i, 1, a] * w1 + rotation[i, 2, a] * w2
        for a in range(3):  # I R^T w
            iw[a] = inertia[i, a, 0] * tmp[0] + inertia[i, a, 1] * tmp[1] + inertia[i, a, 2] * tmp[2]
        _cross_into(cw[0], cw[1], cw[2], l0, l1, l2, tmp, 0)
        for a in range(3):
            momentum[i, 3 + a] = (
                rotation[i, a, 0] * iw[0] + rotation[i, a, 1] * iw[1] + rotation[i, a, 2] * iw[2] + tmp[a]
            )
    # Subtree sums (children come after their parent).
    for i in range(n - 1, -1, -1):
        pa = parent[i]
        if pa >= 0:
            for a in range(6):
                momentum[pa, a] += momentum[i, a]
            for a in range(3):
                mass_moment[pa, a] += mass_moment[i, a]
            subtree_mass[pa] += subtree_mass[i]
    for i in range(n):
        pa = parent[i]
        ax0, ax1, ax2 = world_axis[i, 0], world_axis[i, 1], world_axis[i, 2]
        o0, o1, o2 = origin[i, 0], origin[i, 1], origin[i, 2]
        h0, h1, h2 = momentum[i, 0], momentum[i, 1], momentum[i, 2]
        # p_i = a . (K - o x L) + armature dq
        _cross_into(o0, o1, o2, h0, h1, h2, tmp, 0)
        momentum_gen[i] = (
            ax0 * (momentum[i, 3] - tmp[0])
            + ax1 * (momentum[i, 4] - tmp[1])
            + ax2 * (momentum[i, 5] - tmp[2])
            + armature[i] * dq[i]
        )
        # (C^T dq)_i = -S_i . (v_par x* H_i)
        if pa >= 0:
            vl0, vl1, vl2 = velocity[pa, 0], velocity[pa, 1], velocity[pa, 2]
            w0, w1, w2 = velocity[pa, 3], velocity[pa, 4], velocity[pa, 5]
        else:  # the root: (0, root_w)
            vl0, vl1, vl2 = 0.0, 0.0, 0.0
            w0, w1, w2 = root_w[0], root_w[1], root_w[2]
        _cross_into(w0, w1, w2, h0, h1, h2, cw, 0)  # f_lin = w x L
        _cross_into(w0, w1, w2, momentum[i, 3], momentum[i, 4], momentum[i, 5], tmp, 0)
        f3 = tmp[0]
        f4 = tmp[1]
        f5 = tmp[2]
        _cross_into(vl0, vl1, vl2, h0, h1, h2, tmp, 0)
        f3 += tmp[0]  # f_ang = w x K + v x L
        f4 += tmp[1]
        f5 += tmp[2]
        _cross_into(o0, o1, o2, cw[0], cw[1], cw[2], tmp, 0)
        coriolis_t_dq[i] = -(ax0 * (f3 - tmp[0]) + ax1 * (f4 - tmp[1]) + ax2 * (f5 - tmp[2]))
    gravity_torque(origin, world_axis, mass_moment, subtree_mass, gvec, gravity)


@njit(cache=True)
def gravity_torque(origin, world_axis, mass_moment, subtree_mass, gvec, out):
    """out_i = -a_i . ((sum m c - m o_i) x gvec) [N m]: the torque that holds each joint's
    subtree against the acceleration field gvec [m/s^2, pelvis frame], from the subtree sums
    of a `rigid_body_terms` pass. Linear in gvec, so any field costs one more pass: the
    gravity of the IMU's orientation, or the apparent gravity in an accelerating pelvis
    (minus the accelerometer's specific force)."""
    g0, g1, g2 = gvec[0], gvec[1], gvec[2]
    for i in range(out.shape[0]):
        ms = subtree_mass[i]
        d0 = mass_moment[i, 0] - ms * origin[i, 0]
        d1 = mass_moment[i, 1] - ms * origin[i, 1]
        d2 = mass_moment[i, 2] - ms * origin[i, 2]
        c0 = d1 * g2 - d2 * g1
        c1 = d2 * g0 - d0 * g2
        c2 = d0 * g1 - d1 * g0
        out[i] = -(world_axis[i, 0] * c0 + world_axis[i, 1] * c1 + world_axis[i, 2] * c2)


@njit(cache=True)
def frame_pose_jacobian(
    joint,
    frame_rotation,
    frame_translation,
    columns,
    support,
    rotation,
    origin,
    world_axis,
    position_out,
    rotation_out,
    jacobian_out,
):
    """Pose of a frame on `joint` (placement frame_rotation, frame_translation in its frame)
    and its 6 x len(columns) Jacobian over the joints `columns` (LOCAL_WORLD_ALIGNED at the
    frame origin; support[c] = 0 zeroes a column that does not move the frame), from the
    kinematics `rigid_body_terms` filled in."""
    for a in range(3):
        position_out[a] = (
            origin[joint, a]
            + rotation[joint, a, 0] * frame_translation[0]
            + rotation[joint, a, 1] * frame_translation[1]
            + rotation[joint, a, 2] * frame_translation[2]
        )
        for b in range(3):
            rotation_out[a, b] = (
                rotation[joint, a, 0] * frame_rotation[0, b]
                + rotation[joint, a, 1] * frame_rotation[1, b]
                + rotation[joint, a, 2] * frame_rotation[2, b]
            )
    frame_jacobian_columns(position_out, columns, support, origin, world_axis, jacobian_out)


@njit(cache=True)
def frame_jacobian_columns(position, columns, support, origin, world_axis, jacobian_out):
    """The 6 x len(columns) Jacobian (LOCAL_WORLD_ALIGNED) of a frame at `position` over the
    joints `columns` (support[c] = 0 zeroes a column that does not move the frame): linear
    rows axis x (position - joint origin), angular rows the axis."""
    for k in range(columns.shape[0]):
        j = columns[k]
        s = support[k]
        ax0, ax1, ax2 = world_axis[j, 0] * s, world_axis[j, 1] * s, world_axis[j, 2] * s
        r0 = position[0] - origin[j, 0]
        r1 = position[1] - origin[j, 1]
        r2 = position[2] - origin[j, 2]
        jacobian_out[0, k] = ax1 * r2 - ax2 * r1
        jacobian_out[1, k] = ax2 * r0 - ax0 * r2
        jacobian_out[2, k] = ax0 * r1 - ax1 * r0
        jacobian_out[3, k] = ax0
        jacobian_out[4, k] = ax1
        jacobian_out[5, k] = ax2
