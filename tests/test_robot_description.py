"""The built-in G1 description against the public reference model and the motor facts."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from hmc_app.robot.g1_constants import ALL_JOINTS, HOME_QPOS, JOINT_MOTOR, PALM_SITES, UPPER_BODY_JOINTS
from hmc_app.robot.g1_description import HEAD_CAMERA_FOVY_DEG, build_g1_spec

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "reference" / "unitree_g1" / "g1_29dof_rev_1_0.xml"


def _reference_model() -> mujoco.MjModel:
    if not REFERENCE.is_file():
        pytest.skip(f"reference model not present at {REFERENCE}")
    spec = mujoco.MjSpec.from_file(str(REFERENCE))
    for g in list(spec.geoms):  # its meshes are not shipped; their geoms carry no mass
        if g.type == mujoco.mjtGeom.mjGEOM_MESH:
            spec.delete(g)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    return spec.compile()


def _pose_home(model: mujoco.MjModel) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[2] = 0.7837
    for j, v in HOME_QPOS.items():
        data.qpos[model.joint(j).qposadr[0]] = v
    mujoco.mj_kinematics(model, data)
    return data


def test_total_mass_matches_reference_within_one_percent():
    ref, ours = _reference_model(), build_g1_spec().compile()
    assert mujoco.mj_getTotalmass(ours) == pytest.approx(mujoco.mj_getTotalmass(ref), rel=0.01)


def test_joint_ranges_and_axes_match_reference():
    ref, ours = _reference_model(), build_g1_spec().compile()
    for j in ALL_JOINTS:
        np.testing.assert_allclose(ours.joint(j).range, ref.joint(j).range, atol=1e-6, err_msg=j)
        np.testing.assert_allclose(ours.jnt_axis[ours.joint(j).id], ref.jnt_axis[ref.joint(j).id], atol=1e-9, err_msg=j)


def test_palm_positions_at_home_match_reference_within_2mm():
    ref, ours = _reference_model(), build_g1_spec().compile()
    d_ref, d_ours = _pose_home(ref), _pose_home(ours)
    for site in PALM_SITES:
        err = np.linalg.norm(d_ref.site(site).xpos - d_ours.site(site).xpos)
        assert err < 0.002, f"{site} is {err * 1000:.2f} mm off"


def test_link_inertias_match_reference_in_world_frame():
    ref, ours = _reference_model(), build_g1_spec().compile()
    d_ref, d_ours = _pose_home(ref), _pose_home(ours)
    mujoco.mj_forward(ref, d_ref)
    mujoco.mj_forward(ours, d_ours)
    m_ref = np.zeros((ref.nv, ref.nv))
    m_ours = np.zeros((ours.nv, ours.nv))
    mujoco.mj_fullM(ref, d_ref, m_ref)
    mujoco.mj_fullM(ours, d_ours, m_ours)
    m_ours -= np.diag(ours.dof_armature)  # the reference has no armature
    # Same joint order in both trees, so the inertia matrices compare entry by entry.
    assert np.abs(m_ref - m_ours).max() < 2e-3 * np.abs(m_ref).max()


def test_motors_have_published_torque_limits_and_armature():
    model = build_g1_spec().compile()
    expected = {
        "shoulder_pitch": 25,
        "shoulder_roll": 25,
        "shoulder_yaw": 25,
        "elbow": 25,
        "wrist_roll": 25,
        "wrist_pitch": 5,
        "wrist_yaw": 5,
        "hip_pitch": 88,
        "hip_yaw": 88,
        "waist_yaw": 88,
        "hip_roll": 139,
        "knee": 139,
        "waist_roll": 50,
        "waist_pitch": 50,
        "ankle_pitch": 50,
        "ankle_roll": 50,
    }
    for j in ALL_JOINTS:
        kind = next(k for k in expected if k in j)
        lo, hi = model.actuator(j).forcerange
        assert (lo, hi) == (-expected[kind], expected[kind]), j
        assert model.dof_armature[model.joint(j).dofadr[0]] == pytest.approx(JOINT_MOTOR[j].reflected_inertia)


def test_visual_geometry_is_primitive_only():
    model = build_g1_spec().compile()
    assert model.nmesh == 0
    assert set(model.geom_type) <= {
        int(mujoco.mjtGeom.mjGEOM_CAPSULE),
        int(mujoco.mjtGeom.mjGEOM_SPHERE),
        int(mujoco.mjtGeom.mjGEOM_BOX),
    }


def test_head_camera_has_d435i_field_of_view():
    model = build_g1_spec().compile()
    cam = model.camera("head_camera")
    w, h = model.cam_resolution[cam.id]
    fovy = np.deg2rad(model.cam_fovy[cam.id])
    fovx = 2 * np.degrees(np.arctan(np.tan(fovy / 2) * w / h))
    assert HEAD_CAMERA_FOVY_DEG == pytest.approx(58, abs=1)
    assert fovx == pytest.approx(87, abs=2)
    # The camera sits on the torso at the head.
    assert model.body(model.cam_bodyid[cam.id]).name == "torso_link"


def test_upper_body_is_waist_then_arms():
    assert len(UPPER_BODY_JOINTS) == 17
    assert UPPER_BODY_JOINTS[:3] == ("waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint")
