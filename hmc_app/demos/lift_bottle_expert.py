"""Scripted expert for Lift Bottle: squeeze the bottle between the hand capsules and lift it.

Perception (privileged, noisy): the bottle's centre (x, y, z, each axis with
`PERCEPTION_NOISE`) and its radius (with `RADIUS_NOISE` = 3 mm: a bottle's width is easy to
see). The hands keep the pre-grasp orientation (capsules parallel to the bottle's sides),
turned about the vertical by `HAND_YAW` = 0.3 rad, fingers toward the midline: with the
forearms straight ahead the elbows pressed on the torso's sides for a fifth of the squeeze
(6-15 N, a load on the arm joints that no palm-force estimate can tell from a squeeze);
turned, they stay clear.

Script (same waypoints for all kinds; the capsule centres are placed, the palm targets
follow from the robot's own kinematics):

1. ``reach``: capsule centres beside the bottle at its mid-height, `GAP` = 3 cm outside
   its sides (multi: Cartesian impedance).
2. ``squeeze``: both hands move in. multi: Cartesian impedance with `SQUEEZE_STIFFNESS` =
   300 N/m across the bottle and targets `SQUEEZE_DEPTH_MULTI` = 5 cm inside its surface,
   so each palm pushes about K d = 15 N (30 N of squeeze: twice the 20 N the heaviest,
   slipperiest unseen bottle needs, half the 60 N that crushes it), whatever the bottle's
   exact width; position: the stiff position expert toward `SQUEEZE_DEPTH_POSITION` inside
   the surface (the squeeze is then the arm's stiffness times an error nobody controls);
   compliant: the one soft Cartesian impedance (`COMPLIANT_STIFFNESS` = 400 N/m on every
   axis) toward `SQUEEZE_DEPTH_COMPLIANT` = `SQUEEZE_FORCE` / K = 3.75 cm inside the
   surface, so each palm pushes the same K d = `SQUEEZE_FORCE` = 15 N as the multi kind.
3. ``lift``: up `LIFT` = 16 cm (multi: `CARRY_STIFFNESS` = 600 N/m along x and z); 4. ``hold``: keep it there past the 3 s success hold.
"""

from __future__ import annotations

import numpy as np

from hmc_app.control import CartesianImpedanceProfile, ControlTargets, ExpertProfiles
from hmc_app.control.cartesian_impedance import default_cartesian_damping
from hmc_app.demos.scripted_expert import ScriptedExpert, Segment, compliant_depth
from hmc_app.geometry import rotation_z
from hmc_app.session import ControlSession

__all__ = [
    "LiftBottleExpert",
    "GAP",
    "SQUEEZE_STIFFNESS",
    "SQUEEZE_DEPTH_MULTI",
    "SQUEEZE_DEPTH_POSITION",
    "SQUEEZE_FORCE",
    "SQUEEZE_DEPTH_COMPLIANT",
    "LIFT",
    "RADIUS_NOISE",
    "HAND_YAW",
]

GAP = 0.03  # [m]
SQUEEZE_STIFFNESS = 300.0  # [N/m], across the bottle (pelvis y)
CARRY_STIFFNESS = 600.0  # [N/m], along x and z
SQUEEZE_DEPTH_MULTI = 0.05  # [m]
SQUEEZE_DEPTH_POSITION = 0.02  # [m]
#: Intended squeeze per palm [N] (the multi kind's K d), and the compliant kind's depth [m] for it.
SQUEEZE_FORCE = SQUEEZE_STIFFNESS * SQUEEZE_DEPTH_MULTI
SQUEEZE_DEPTH_COMPLIANT = compliant_depth(SQUEEZE_FORCE)
LIFT = 0.16  # [m]
RADIUS_NOISE = 0.003  # [m]
#: Each hand turned about the vertical by this [rad], fingers toward the body's midline.
HAND_YAW = 0.3
#: While lifting the operator corrects the hands' height only (they watch the bottle rise).
_HEIGHT = (False, False, True)


def _capsule_offsets(session: ControlSession) -> np.ndarray:
    """(2, 3) pelvis-frame vectors from each palm site to its hand capsule's centre."""
    m, d = session.sim.model, session.sim.data
    rot = d.xmat[m.body("pelvis").id].reshape(3, 3)
    out = np.zeros((2, 3))
    for h, side in enumerate(("left", "right")):
        g = m.geom(f"{side}_hand_collision").id
        out[h] = rot.T @ (d.geom_xpos[g] - d.site(f"{side}_palm").xpos)
    return out


class LiftBottleExpert(ScriptedExpert):
    task_name = "lift_bottle"

    def perceive(self, session: ControlSession) -> dict:
        d = session.sim.data
        b = session.sim.model.body("bottle").id
        centre = self.world_to_pelvis(session, d.xpos[b] + self.noise(3))
        radius = session.sim.task.params.radius + float(
            np.clip(self.rng.normal(0, RADIUS_NOISE), -0.006, 0.006) * self.noise_scale
        )
        return {"bottle_center": centre, "radius": float(radius)}

    def script(self, session: ControlSession, start: ControlTargets) -> list[Segment]:
        c, r = self.estimate["bottle_center"], self.estimate["radius"]
        capsule_radius = session.sim.model.geom_size[session.sim.model.geom("right_hand_collision").id][0]
        rot = start.palm_rotation.copy()
        offsets = _capsule_offsets(session)
        for h, sign in enumerate((-1.0, 1.0)):
            yaw = rotation_z(sign * HAND_YAW)  # fingers toward the midline, elbows out
            rot[h] = yaw @ rot[h]
            offsets[h] = yaw @ offsets[h]

        def palms(lateral: float, dz: float = 0.0) -> np.ndarray:
            """Palm targets putting the capsule centres `lateral` [m] from the bottle axis."""
            centres = np.array([c + [0.0, lateral, dz], c + [0.0, -lateral, dz]])
            return centres - offsets

        k = np.array([CARRY_STIFFNESS, SQUEEZE_STIFFNESS, CARRY_STIFFNESS, 10.0, 10.0, 10.0])
        squeeze = ExpertProfiles(
            cartesian_impedance=CartesianImpedanceProfile(
                stiffness=np.tile(k, (2, 1)), damping=np.tile(default_cartesian_damping(k), (2, 1))
            )
        )
        depth = {
            "multi": SQUEEZE_DEPTH_MULTI,
            "position": SQUEEZE_DEPTH_POSITION,
            "compliant": SQUEEZE_DEPTH_COMPLIANT,
        }[self.kind]
        touch = r + capsule_radius
        return [
            Segment("reach", 1.5, palms(touch + GAP), rot, "cartesian_impedance", squeeze),
            Segment("squeeze", 1.5, palms(touch - depth), rot, "cartesian_impedance", squeeze, correct=False),
            Segment("lift", 2.0, palms(touch - depth, LIFT), rot, "cartesian_impedance", squeeze, correct=_HEIGHT),
            Segment("hold", 5.0, palms(touch - depth, LIFT), rot, "cartesian_impedance", squeeze, correct=_HEIGHT),
        ]
