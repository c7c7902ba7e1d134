"""Loading a user's G1 MJCF (`--robot-xml PATH`), for example MuJoCo Menagerie's with meshes.

The file must describe a G1 with the standard 29 joint names and a body named `pelvis`
carrying a free joint. Its own actuators, sensors and keyframes are replaced by hmc_app's
(SDK2-law motors with the published torque limits, IMU sensors); palm sites and the head
camera are added where missing. Joint armature of zero is set from the motor table.
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from hmc_app.errors import RobotDescriptionError
from hmc_app.robot.g1_constants import ALL_JOINTS, JOINT_MOTOR
from hmc_app.robot.g1_description import equip_g1_spec

__all__ = ["load_robot_spec"]


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def load_robot_spec(path: str | Path) -> mujoco.MjSpec:
    """Parse and check a G1 MJCF; raise `RobotDescriptionError` naming what is wrong."""
    p = Path(path)
    if not p.is_file():
        raise RobotDescriptionError(f"--robot-xml {p}: no such file")
    try:
        spec = mujoco.MjSpec.from_file(str(p))
    except Exception as exc:  # MuJoCo's parser raises plain ValueError with its message
        raise RobotDescriptionError(f"--robot-xml {p}: not a valid MJCF file ({_first_line(exc)})") from None
    have = {j.name for j in spec.joints}
    missing = [j for j in ALL_JOINTS if j not in have]
    if missing:
        raise RobotDescriptionError(
            f"--robot-xml {p}: not a G1 29-DoF description; missing joints: {', '.join(missing)}"
        )
    if spec.body("pelvis") is None:
        raise RobotDescriptionError(f"--robot-xml {p}: no body named 'pelvis'")
    for collection in (spec.actuators, spec.sensors, spec.keys):
        for item in list(collection):
            spec.delete(item)
    for name in ALL_JOINTS:
        joint = spec.joint(name)
        if joint.armature == 0:
            joint.armature = JOINT_MOTOR[name].reflected_inertia
    equip_g1_spec(spec)
    try:
        spec.compile()
    except Exception as exc:
        raise RobotDescriptionError(f"--robot-xml {p}: does not compile ({_first_line(exc)})") from None
    return spec
