"""Rotations against MuJoCo's and pinocchio's own, and the compiled kernel against them."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from hmc_app import geometry as G
from hmc_app.control.hand_kinematics import log3


def _random_rotations(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternions_map_to_mujocos_rotation_matrices_in_both_orders():
    for q in _random_rotations(50):
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q)  # MuJoCo: (w, x, y, z)
        np.testing.assert_allclose(G.quaternion_wxyz_to_matrix(q), m.reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(G.quaternion_xyzw_to_matrix(np.r_[q[1:], q[0]]), m.reshape(3, 3), atol=1e-12)


def test_matrix_to_quaternion_inverts_and_keeps_w_non_negative():
    for q in _random_rotations(50, seed=1):
        r = G.quaternion_wxyz_to_matrix(q)
        x, y, z, w = G.matrix_to_quaternion_xyzw(r)
        assert w >= 0
        np.testing.assert_allclose(np.abs([w, x, y, z] @ q), 1.0, atol=1e-12)  # the same rotation, up to sign
    # the half-turns, where w = 0 and the trace branch does not apply
    for r in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])):
        np.testing.assert_allclose(G.quaternion_xyzw_to_matrix(G.matrix_to_quaternion_xyzw(r)), r, atol=1e-12)


def test_axis_rotations_and_yaw_quaternion_agree_with_mujoco():
    for angle in (-2.5, -0.3, 0.0, 0.7, 3.0):
        for axis, f in (
            (np.array([1.0, 0, 0]), G.rotation_x),
            (np.array([0, 1.0, 0]), G.rotation_y),
            (np.array([0, 0, 1.0]), G.rotation_z),
        ):
            q = np.zeros(4)
            mujoco.mju_axisAngle2Quat(q, axis, angle)
            np.testing.assert_allclose(f(angle), G.quaternion_wxyz_to_matrix(q), atol=1e-12)
        q = np.zeros(4)
        mujoco.mju_axisAngle2Quat(q, np.array([0, 0, 1.0]), angle)
        np.testing.assert_allclose(G.yaw_quaternion_wxyz(angle), q, atol=1e-12)


def test_6d_rotation_round_trips_and_projects_a_noisy_prediction_onto_a_rotation():
    r = G.quaternion_wxyz_to_matrix(_random_rotations(20, seed=2))
    np.testing.assert_allclose(G.rotation_from_6d(G.rotation_to_6d(r)), r, atol=1e-12)
    noisy = G.rotation_to_6d(r) + np.random.default_rng(3).normal(scale=0.05, size=(20, 6))
    back = G.rotation_from_6d(noisy)
    np.testing.assert_allclose(back @ np.swapaxes(back, -1, -2), np.broadcast_to(np.eye(3), back.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(back), 1.0, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-8, 0.4, 2.0, np.pi - 1e-6, np.pi])
def test_so3_log_matches_pinocchio_and_the_compiled_kernel(angle):
    rng = np.random.default_rng(4)
    for _ in range(10):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        r = pin.exp3(angle * axis)
        ours = G.so3_log(r)
        np.testing.assert_allclose(pin.exp3(ours), r, atol=1e-7)  # the same rotation
        assert np.linalg.norm(ours) == pytest.approx(angle, abs=1e-6)
        if angle < np.pi - 1e-3:  # at pi, +axis and -axis are both right
            np.testing.assert_allclose(ours, pin.log3(r), atol=1e-9)
        np.testing.assert_allclose(log3(np.ascontiguousarray(r)), ours, atol=1e-7)
