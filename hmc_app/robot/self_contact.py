"""Whether an arm touches the rest of the robot, from the robot's own model.

The palm-force estimate explains the joint torques by one contact at each palm
(`hmc_app.control.force_estimator`). When an arm also presses on the robot itself (an
elbow squeezed against the torso while the hand pushes a drawer front), the torques
carry a second, internal contact the estimate cannot tell apart: the number it shows is
then wrong by tens of percent, whatever its conditioning. A real robot knows its own
geometry and joint angles, so it can tell when that happens: `SelfContactCheck` poses
the robot's collision model (the upper body on a fixed pelvis, as the IK's model: legs
and floating base removed) at the measured joint angles and reports, per arm, whether any
geom of that arm lies within `SELF_CONTACT_MARGIN` of a robot geom that is not on the same
arm (the other arm, the torso, the pelvis, the head). It reads joint angles only, never
the simulator's contacts.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.robot.ik import robot_only_spec
from hmc_app.vocabulary import HANDS

__all__ = ["SelfContactCheck", "SELF_CONTACT_MARGIN", "arm_geoms"]

#: Geom distance [m] at or below which two robot parts count as touching: the arm's
#: collision capsules are the links' outer hulls, so a few millimetres of margin covers
#: the soft contact's penetration and the joint angles' small errors.
SELF_CONTACT_MARGIN = 0.005


def arm_geoms(model: mujoco.MjModel) -> np.ndarray:
    """(2, ngeom) masks, left and right (`HANDS` order), of the geoms of each arm: the bodies
    from its shoulder pitch link out to the hand."""
    out = np.zeros((2, model.ngeom), dtype=bool)
    for h, side in enumerate(HANDS):
        bodies = {model.body(f"{side}_shoulder_pitch_link").id}
        for b in range(model.nbody):  # parents come before their children
            if model.body_parentid[b] in bodies:
                bodies.add(b)
        out[h] = np.isin(model.geom_bodyid, list(bodies))
    return out


class SelfContactCheck:
    """robot_spec: the robot's `MjSpec` (the built-in G1 when None). `touching(q)` with the
    upper-body joint angles q [rad] (`UPPER_BODY_JOINTS` order) returns (2,) bools, left and
    right arm: that arm is within the margin of another part of the robot."""

    def __init__(self, robot_spec: mujoco.MjSpec | None = None, margin: float = SELF_CONTACT_MARGIN) -> None:
        if robot_spec is None:
            from hmc_app.robot.g1_description import build_g1_spec

            robot_spec = build_g1_spec()
        self.model = robot_only_spec(robot_spec).compile()
        m = self.model
        m.geom_margin[:] = float(margin)
        self.margin = float(margin)
        self.data = mujoco.MjData(m)
        self._qadr = np.array([m.joint(j).qposadr[0] for j in UPPER_BODY_JOINTS])
        self._arm = arm_geoms(m)

    def touching(self, q: np.ndarray) -> np.ndarray:
        d = self.data
        d.qpos[self._qadr] = np.asarray(q, dtype=float)
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        out = np.zeros(2, dtype=bool)
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            close = d.contact.dist[: d.ncon] <= self.margin
            for h in range(2):
                arm = self._arm[h]
                out[h] = bool(np.any(close & (arm[geoms[:, 0]] != arm[geoms[:, 1]])))
        return out
