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
   its sides (multi: the position expert, free space); ends once both palms are within
   `REACH_TOLERANCE` = 1.5 cm of their targets.
2. ``squeeze``: both hands move in. multi: Cartesian impedance with `SQUEEZE_STIFFNESS` =
   300 N/m across the bottle and targets `SQUEEZE_DEPTH_MULTI` = 5 cm inside its surface,
   so each palm pushes about K d = 15 N (30 N of squeeze: twice the 20 N the heaviest,
   slipperiest unseen bottle needs, half the 60 N that crushes it), whatever the bottle's
   exact width; position: the stiff position expert toward `SQUEEZE_DEPTH_POSITION` inside
   the surface (the squeeze is then the arm's stiffness times an error nobody controls);
   compliant: the one soft Cartesian impedance (`COMPLIANT_STIFFNESS` = 400 N/m on every
   axis) toward `SQUEEZE_DEPTH_COMPLIANT` = `SQUEEZE_FORCE` / K = 3.75 cm inside the
   surface, so each palm pushes the same K d = `SQUEEZE_FORCE` = 15 N as the multi kind.
   Ends once each palm's estimated push toward the bottle reaches `SQUEEZE_SENSED` = 10 N
   (held 0.1 s).
3. ``lift``: up `LIFT` = 16 cm (multi: `CARRY_STIFFNESS` = 600 N/m along x and z); ends once
   both palms have risen `LIFTED` = 0.8 `LIFT`.
4. ``hold``: keep it there past the 3 s success hold.
"""

from __future__ import annotations

import numpy as np

from hmc_app.control import CartesianImpedanceProfile, ControlTargets, ExpertProfiles
from hmc_app.control.cartesian_impedance import default_cartesian_damping
from hmc_app.demos.scripted_expert import Phase, ScriptedExpert, Segment, compliant_depth
from hmc_app.demos.triggers import AllOf, Arrived, Contact, Moved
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
    "REACH_TOLERANCE",
    "SQUEEZE_SENSED",
    "LIFTED",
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
#: The reach ends once both palms are within this [m] of their targets.
REACH_TOLERANCE = 0.015
#: The squeeze ends once each palm's estimated push toward the bottle reaches this [N]
#: (two thirds of the intended `SQUEEZE_FORCE`: the squeeze keeps building while the lift begins).
SQUEEZE_SENSED = 10.0
#: The lift ends once both palms have risen this much [m] (the bottle is off the table).
LIFTED = 0.8 * LIFT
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
    PHASES = (
        Phase("reach", "position", "free-space approach: the capsules beside the bottle, GAP outside its sides"),
        Phase("squeeze", "cartesian_impedance", "close on the bottle; the spring sets the squeeze, K d"),
        Phase("lift", "cartesian_impedance", "raise it LIFT, squeezing on"),
        Phase("hold", "cartesian_impedance", "keep it up past the task's hold time"),
    )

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
            "position": SQUEEZE_DEPTH_POSITION,
            "cartesian_impedance": SQUEEZE_DEPTH_COMPLIANT if self.kind == "compliant" else SQUEEZE_DEPTH_MULTI,
        }.get(self.expert_of("squeeze"), SQUEEZE_DEPTH_MULTI)
        touch = r + capsule_radius
        # Each palm pushes toward the bottle's axis: the left (+y side) along -y, the right along +y.
        squeezing = AllOf(
            hold=0.1,
            triggers=(
                Contact(hand=0, direction=(0.0, -1.0, 0.0), force=SQUEEZE_SENSED),
                Contact(hand=1, direction=(0.0, 1.0, 0.0), force=SQUEEZE_SENSED),
            ),
        )

        def seg(name: str, duration: float, pos: np.ndarray, **kw) -> Segment:
            return Segment(name, duration, pos, rot, self.expert_of(name), squeeze, **kw)

        return [
            seg("reach", 1.5, palms(touch + GAP), until=Arrived(tolerance=REACH_TOLERANCE)),
            seg("squeeze", 1.5, palms(touch - depth), correct=False, until=squeezing),
            seg(
                "lift",
                2.0,
                palms(touch - depth, LIFT),
                correct=_HEIGHT,
                until=Moved(direction=(0.0, 0.0, 1.0), distance=LIFTED),
            ),
            seg("hold", 5.0, palms(touch - depth, LIFT), correct=_HEIGHT),
        ]
