"""The robot-side pinocchio model against MuJoCo's dynamics of the same robot."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.robot.g1_description import build_g1_spec
from hmc_app.robot.robot_model import RobotModel


@pytest.fixture(scope="module")
def models():
    m = build_g1_spec().compile()
    return m, RobotModel(m)


def _random_state(m, rng):
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    qa = [m.joint(j).qposadr[0] for j in UPPER_BODY_JOINTS]
    va = [m.joint(j).dofadr[0] for j in UPPER_BODY_JOINTS]
    d.qpos[qa] += rng.uniform(-0.5, 0.5, len(qa))
    quat = rng.normal(size=4) * [0.2, 0.2, 0.2, 1.0] + [1, 0, 0, 0]
    d.qpos[3:7] = quat / np.linalg.norm(quat)
    mujoco.mj_forward(m, d)
    return d, qa, va


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gravity_torques_and_mass_matrix_match_mujoco(models, seed):
    m, rm = models
    d, qa, va = _random_state(m, np.random.default_rng(seed))
    rm.update(d.qpos[qa], np.zeros(len(qa)), d.qpos[3:7])
    # With zero velocities MuJoCo's bias force on the upper joints is their gravity load.
    np.testing.assert_allclose(rm.gravity_torques(), d.qfrc_bias[va], atol=1e-8)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    np.testing.assert_allclose(rm.mass_matrix(), full[np.ix_(va, va)], atol=1e-8)


def test_coriolis_matches_mujoco_bias_with_velocity(models):
    m, rm = models
    rng = np.random.default_rng(5)
    d, qa, va = _random_state(m, rng)
    d.qpos[3:7] = [1, 0, 0, 0]
    d.qvel[:] = 0
    d.qvel[va] = rng.uniform(-2, 2, len(va))
    mujoco.mj_forward(m, d)
    rm.update(d.qpos[qa], d.qvel[va], d.qpos[3:7])
    np.testing.assert_allclose(rm.coriolis_matrix() @ d.qvel[va] + rm.gravity_torques(), d.qfrc_bias[va], atol=1e-6)


def test_palm_pose_and_jacobian_match_mujoco(models):
    m, rm = models
    d, qa, va = _random_state(m, np.random.default_rng(3))
    rm.update(d.qpos[qa], np.zeros(len(qa)), d.qpos[3:7])
    r_pelvis, p_pelvis = d.xmat[m.body("pelvis").id].reshape(3, 3), d.xpos[m.body("pelvis").id]
    for site in ("left_palm", "right_palm"):
        p, r = rm.frame_pose(site)
        np.testing.assert_allclose(r_pelvis @ p + p_pelvis, d.site(site).xpos, atol=1e-9)
        np.testing.assert_allclose(r_pelvis @ r, d.site(site).xmat.reshape(3, 3), atol=1e-9)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, d, jp, jr, m.site(site).id)
        jac = rm.frame_jacobian(site)
        np.testing.assert_allclose(r_pelvis @ jac[:3], jp[:, va], atol=1e-9)
        np.testing.assert_allclose(r_pelvis @ jac[3:], jr[:, va], atol=1e-9)
