"""`--robot-xml`: any G1 MJCF with the standard joint names runs; anything else is refused
with a message naming what is missing."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from hmc_app.errors import RobotDescriptionError
from hmc_app.robot.g1_description import build_g1_spec
from hmc_app.robot.robot_model import RobotModel
from hmc_app.robot.robot_xml import load_robot_spec
from hmc_app.sim.simulation import Simulation
from tests.conftest import EmptyScene, run
from tests.test_robot_description import REFERENCE


def _reference_without_meshes(tmp_path: Path) -> Path:
    """The public G1 MJCF with its mesh visuals removed (the meshes are not shipped)."""
    if not REFERENCE.is_file():
        pytest.skip(f"reference model not present at {REFERENCE}")
    spec = mujoco.MjSpec.from_file(str(REFERENCE))
    for g in list(spec.geoms):
        if g.type == mujoco.mjtGeom.mjGEOM_MESH:
            spec.delete(g)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    path = tmp_path / "g1_reference.xml"
    path.write_text(spec.to_xml())
    return path


def test_a_third_party_g1_mjcf_runs_in_the_simulator(tmp_path):
    path = _reference_without_meshes(tmp_path)
    sim = Simulation(EmptyScene(), robot_xml=str(path))
    run(sim, 0.5)
    assert sim.data.qpos[2] > 0.7  # standing
    # Its palms sit where the built-in model's do (same kinematics).
    ours = Simulation(EmptyScene())
    run(ours, 0.5)
    for site in ("left_palm", "right_palm"):
        assert np.linalg.norm(sim.data.site(site).xpos - ours.data.site(site).xpos) < 0.01
    RobotModel(sim.model)  # the robot-side model builds from it too


def test_mjcf_with_missing_meshes_is_refused_with_the_reason(tmp_path):
    if not REFERENCE.is_file():
        pytest.skip("reference model not present")
    with pytest.raises(RobotDescriptionError, match="g1_29dof_rev_1_0.xml"):
        load_robot_spec(REFERENCE)


def test_a_non_g1_model_is_refused_naming_the_missing_joints(tmp_path):
    path = tmp_path / "arm.xml"
    path.write_text("""<mujoco><worldbody><body name="pelvis"><freejoint/>
      <geom size="0.1"/><body name="l"><joint name="left_elbow_joint"/><geom size="0.05"/></body>
      </body></worldbody></mujoco>""")
    with pytest.raises(RobotDescriptionError) as err:
        load_robot_spec(path)
    msg = str(err.value)
    assert "missing joints" in msg and "left_hip_pitch_joint" in msg and "left_elbow_joint" not in msg


def test_not_an_mjcf_file_is_refused(tmp_path):
    path = tmp_path / "junk.xml"
    path.write_text("this is not xml")
    with pytest.raises(RobotDescriptionError, match="not a valid MJCF"):
        load_robot_spec(path)
    with pytest.raises(RobotDescriptionError, match="no such file"):
        load_robot_spec(tmp_path / "absent.xml")


def test_our_own_description_round_trips_through_xml(tmp_path):
    path = tmp_path / "ours.xml"
    path.write_text(build_g1_spec().to_xml())
    model = load_robot_spec(path).compile()
    assert model.nu == 29
