"""mink IK for arms and waist (hmc_app.robot.ik)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import HOME_QPOS, UPPER_BODY_JOINTS, posture
from hmc_app.robot.ik import ArmWaistIK, IKObstacle


@pytest.fixture(scope="module")
def ik() -> ArmWaistIK:
    return ArmWaistIK()


def _home(ik: ArmWaistIK):
    ik.reset(posture(HOME_QPOS, UPPER_BODY_JOINTS))
    p = np.array([ik.palm_pose(h)[0] for h in range(2)])
    r = np.array([ik.palm_pose(h)[1] for h in range(2)])
    return p, r


def test_ik_puts_the_palm_on_a_reachable_target_within_a_few_mm(ik):
    p, r = _home(ik)
    target = p.copy()
    target[0] += [0.08, 0.02, 0.06]
    target[1] += [0.05, -0.03, 0.1]
    for _ in range(25):  # half a second at 50 Hz
        ik.solve(target, r)
    for h in range(2):
        assert np.linalg.norm(ik.palm_pose(h)[0] - target[h]) < 0.005


def test_ik_respects_joint_limits_for_an_unreachable_target(ik):
    p, r = _home(ik)
    far = p + np.array([[1.5, 1.0, 1.0], [1.5, -1.0, -1.0]])
    for _ in range(50):
        q = ik.solve(far, r)
    m = ik.model
    lo, hi = m.jnt_range[[m.joint(j).id for j in UPPER_BODY_JOINTS]].T
    assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)


def test_ik_keeps_the_hands_out_of_the_torso(ik):
    p, r = _home(ik)
    inside = p.copy()
    inside[:, :] = [0.05, 0.0, 0.15]  # both palms into the chest
    for _ in range(50):
        ik.solve(inside, r)
    m, d = ik.model, ik.configuration.data
    mujoco.mj_forward(m, d)
    torso = [m.geom(n).id for n in ("torso_collision", "pelvis_collision")]
    hands = [
        m.geom(n).id
        for n in ("left_hand_collision", "right_hand_collision", "left_wrist_collision", "right_wrist_collision")
    ]
    fromto = np.zeros(6)
    for a in hands:
        for b in torso:
            assert mujoco.mj_geomDistance(m, d, a, b, 0.1, fromto) > 0.0


def test_ik_waist_follows_the_waist_target(ik):
    p, r = _home(ik)
    q = None
    for _ in range(25):
        q = ik.solve(p, r, waist=np.array([0.3, 0.0, 0.1]))
    assert q is not None
    np.testing.assert_allclose(q[:3], [0.3, 0.0, 0.1], atol=0.03)


def test_ik_avoids_an_obstacle_box():
    ik = ArmWaistIK(obstacles=(IKObstacle("table", (0.3, 0.4, 0.02)),))
    p, r = _home(ik)
    ik.set_obstacle_pose("table", [0.25, 0.0, p[0, 2] - 0.12])
    below = p.copy()
    below[:, 0] += 0.2
    below[:, 2] -= 0.25  # under the table top
    for _ in range(50):
        ik.solve(below, r)
    m, d = ik.model, ik.configuration.data
    mujoco.mj_forward(m, d)
    top = m.geom("obstacle_table").id
    fromto = np.zeros(6)
    for n in ("left_hand_collision", "right_hand_collision"):
        assert mujoco.mj_geomDistance(m, d, m.geom(n).id, top, 0.1, fromto) > -0.003


def test_ik_rejects_non_finite_targets(ik):
    p, r = _home(ik)
    p[0, 0] = np.nan
    with pytest.raises(ConfigError):
        ik.solve(p, r)
