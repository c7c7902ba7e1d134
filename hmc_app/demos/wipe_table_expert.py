"""Scripted expert for Wipe Table: press the right palm on the table and raster over the marks.

Perception (privileged, noisy): the table-top height and the marker region's centre, each
axis with `PERCEPTION_NOISE` (scripted_expert), and the table's near edge. The hand stays
flat; the script knows from the robot's own kinematics where the hand capsule touches
relative to the palm site.

Posture. Standing at the task's initial height with the waist leaning 0.4 rad, the right
arm must reach nearly straight down to the table for the raster's nearer lines: the elbow
then sits in the G1's singular band (1.3-1.6 rad, the upper arm and forearm in line), where
the arm can neither push down with its joints nor tell a palm force from a palm moment in
its torques. So the operator first crouches by `CROUCH` = 6 cm, which keeps the elbow near
0.7-1.2 rad over the whole region. And the hand turns about the vertical as it moves
inward, from `HAND_YAW` = 0.3 rad at the outer end of a line to 1.2 rad at the inner end
(pelvis y from `YAW_Y`), fingers toward the body's midline, so the forearm comes in from
outside and the wrist stays off the right thigh (held straight, it pressed on the hip for a
sixth to a third of the contact time). Raster lines stay `EDGE_MARGIN` = 3 cm inside the
table's near edge.

Script (all kinds share the waypoints):

1. ``approach`` (multi: the position expert, free space), two steps: ``crouch``, the pelvis
   lowers by `CROUCH` over `CROUCH_TIME` while the palm rises by `HOVER` above its height
   over the floor; ``over_line``, the palm over the first raster line, `HOVER` = 4 cm above
   the estimated touch height, until it is within `APPROACH_TOLERANCE` = 1.5 cm of there.
2. ``press``: down onto the table, until the palm's estimated push on it reaches
   `PRESS_SENSED` = 10 N (held 0.1 s). multi: hybrid force-position, `PRESS_FORCE` = 15 N along
   -z (pelvis frame), x-y held by stiffness, blended in over 0.4 s; position: the position
   expert toward `PRESS_DEPTH` = 1 cm below the estimated touch height (a position
   interface can only press by aiming into the surface); compliant: the one soft Cartesian
   impedance (`COMPLIANT_STIFFNESS` = 400 N/m) toward `COMPLIANT_PRESS_DEPTH` =
   `PRESS_FORCE` / K = 3.75 cm below the estimated touch height, so the spring presses
   about the hybrid set-point, K d = 15 N, when the estimate is right (a 1.5 cm height
   error makes it 9 or 21 N instead of no contact or a hard press).
3. ``wipe`` (steps ``wipe_<k>``, ``shift_<k>``): `RASTER_LINES` lines along y,
   `RASTER_SPACING` apart in x, covering the region's `+/-RASTER_HALF_Y` at `WIPE_SPEED`,
   alternating direction, in contact, with the press's expert (multi: hybrid).
4. ``lift``: back to the hover height (multi: the position expert).

The noise is what separates the kinds: the force set-point does not care where the table
is, the position target does (a 1.5 cm height error is either no contact or a hard press),
and the soft spring sits in between (the error changes the force by K times the error).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hmc_app.control import (
    CartesianImpedanceProfile,
    ControlTargets,
    ExpertProfiles,
    HybridForcePositionProfile,
)
from hmc_app.demos.scripted_expert import Phase, ScriptedExpert, Segment, compliant_depth
from hmc_app.demos.triggers import Arrived, Contact
from hmc_app.geometry import rotation_z
from hmc_app.session import ControlSession
from hmc_app.sim.tasks.wipe_table import CELL_SIZE, MARKER_COLS, TABLE_NEAR_EDGE_X
from hmc_app.sim.whole_body import BASE_HEIGHT_RANGE

__all__ = [
    "WipeTableExpert",
    "CROUCH",
    "CROUCH_TIME",
    "HAND_YAW",
    "YAW_Y",
    "EDGE_MARGIN",
    "PRESS_FORCE",
    "PRESS_DEPTH",
    "COMPLIANT_PRESS_DEPTH",
    "HOVER",
    "RASTER_LINES",
    "RASTER_SPACING",
    "RASTER_HALF_Y",
    "WIPE_SPEED",
    "APPROACH_TOLERANCE",
    "PRESS_SENSED",
]

PRESS_FORCE = 15.0  # [N]
PRESS_DEPTH = 0.01  # [m]
#: Compliant kind: palm target depth below the estimated touch height [m], K d = PRESS_FORCE.
COMPLIANT_PRESS_DEPTH = compliant_depth(PRESS_FORCE)
HOVER = 0.04  # [m]
RASTER_LINES = 7
RASTER_SPACING = 0.025  # [m]: 15 cm of lines over the 12 cm region, for the noise and the contact point wandering along the tilted hand
RASTER_HALF_Y = MARKER_COLS * CELL_SIZE / 2 + 0.02  # [m]
WIPE_SPEED = 0.08  # [m/s]
EDGE_MARGIN = 0.03  # [m], raster lines at least this far inside the table's near edge
CROUCH = 0.06  # [m] of pelvis height
CROUCH_TIME = 0.5  # [s]
#: Hand yaw about the pelvis z axis [rad] at the contact point's pelvis y = YAW_Y [m]
#: (outer, inner), linear in between and held beyond.
HAND_YAW = (0.3, 1.2)
YAW_Y = (-0.32, -0.14)
#: The approach ends once the palm is within this [m] of its hover target.
APPROACH_TOLERANCE = 0.015
#: The press ends once the palm's estimated push on the table reaches this [N]
#: (two thirds of `PRESS_FORCE`).
PRESS_SENSED = 10.0
_HAND = 1  # right


def _hand_contact_offset(session: ControlSession) -> np.ndarray:
    """Pelvis-frame vector from the right palm site to the contact point of the right
    hand capsule on a table under it (one radius below its lower end, moved halfway to its middle in x-y), at the current posture: where the
    hand meets a table under it."""
    m, d = session.sim.model, session.sim.data
    g = m.geom("right_hand_collision").id
    centre = d.geom_xpos[g]
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    radius, half = m.geom_size[g][:2]
    ends = [centre + half * axis, centre - half * axis]
    lowest = min(ends, key=lambda e: e[2]) - np.array([0.0, 0.0, radius])
    # Pressed, the hand tilts and the contact moves from the lower end toward the middle:
    # aim between them in x-y.
    lowest[:2] = 0.5 * (lowest[:2] + centre[:2])
    rot = d.xmat[m.body("pelvis").id].reshape(3, 3)
    return rot.T @ (lowest - d.site("right_palm").xpos)


class WipeTableExpert(ScriptedExpert):
    task_name = "wipe_table"
    PHASES = (
        Phase("approach", "position", "crouch, then the palm over the first raster line, HOVER above the table"),
        Phase("press", "hybrid", "down onto the table until the palm feels the press"),
        Phase("wipe", "hybrid", "the raster lines, sliding in contact at PRESS_FORCE"),
        Phase("lift", "position", "back up to the hover height"),
    )

    def perceive(self, session: ControlSession) -> dict:
        p = session.sim.task.params
        n = self.noise(3)
        top_world = p.table_height + n[2]
        centre_world = np.array([p.region_center[0] + n[0], p.region_center[1] + n[1], top_world])
        centre = self.world_to_pelvis(session, centre_world)
        edge = self.world_to_pelvis(session, [TABLE_NEAR_EDGE_X, 0.0, top_world])
        return {"region_center": centre, "table_top": float(centre[2]), "near_edge_x": float(edge[0])}

    def script(self, session: ControlSession, start: ControlTargets) -> list[Segment]:
        est = self.estimate
        offset = _hand_contact_offset(session)
        rot = start.palm_rotation.copy()

        def yaw_at(y: float) -> np.ndarray:
            return rotation_z(float(np.interp(y, YAW_Y, HAND_YAW)))

        stand = session.sim.task.initial_whole_body()
        crouched = dataclasses.replace(stand, base_height=max(BASE_HEIGHT_RANGE[0], stand.base_height - CROUCH))
        drop = stand.base_height - crouched.base_height  # the table rises by this in the pelvis frame
        left = start.palm_position[0].copy()
        centre = est["region_center"]

        def palm_at(x: float, y: float, z_above_touch: float) -> np.ndarray:
            pos = np.array([left, np.zeros(3)])
            pos[_HAND] = np.array([x, y, centre[2] + drop + z_above_touch]) - yaw_at(y) @ offset
            return pos

        def rot_at(y: float) -> np.ndarray:
            out = rot.copy()
            out[_HAND] = yaw_at(y) @ rot[_HAND]
            return out

        cart = ExpertProfiles(cartesian_impedance=CartesianImpedanceProfile.uniform(400.0, 10.0))
        k_xy = np.array([800.0, 800.0, 800.0, 10.0, 10.0, 10.0])
        hybrid = HybridForcePositionProfile.pressing(
            "right",
            [0.0, 0.0, -1.0],
            PRESS_FORCE,
            stiffness=np.tile(k_xy, (2, 1)),
            damping=np.tile(2.0 * np.sqrt(k_xy * np.array([1, 1, 1, 0.01, 0.01, 0.01])), (2, 1)),
        )
        press = ExpertProfiles(cartesian_impedance=cart.cartesian_impedance, hybrid=hybrid)
        contact_depth = {"position": -PRESS_DEPTH, "cartesian_impedance": -COMPLIANT_PRESS_DEPTH}
        # The multi kind's Cartesian impedance (a matrix cell) presses as the compliant kind does.
        z_press = contact_depth.get(self.expert_of("press"), 0.0)
        z_wipe = contact_depth.get(self.expert_of("wipe"), 0.0)
        xs = centre[0] + (np.arange(RASTER_LINES) - (RASTER_LINES - 1) / 2) * RASTER_SPACING
        xs = np.maximum(xs, est["near_edge_x"] + EDGE_MARGIN)
        y0, y1 = centre[1] - RASTER_HALF_Y, centre[1] + RASTER_HALF_Y
        held = start.palm_position.copy()
        # The palm rises by the pelvis drop and the hover height (relative to the pelvis), so
        # that it clears the table while the pelvis, faster than the palm's target, lowers.
        held[_HAND, 2] += drop + HOVER
        approach = self.expert_of("approach")
        segs = [
            Segment(
                "crouch", CROUCH_TIME, held, rot, approach, cart, whole_body=crouched, correct=False, phase="approach"
            ),
            Segment(
                "over_line",
                2.0,
                palm_at(xs[0], y0, HOVER),
                rot_at(y0),
                approach,
                cart,
                phase="approach",
                until=Arrived(hand=_HAND, tolerance=APPROACH_TOLERANCE),
            ),
            Segment(
                "press",
                1.5,
                palm_at(xs[0], y0, z_press),
                rot_at(y0),
                self.expert_of("press"),
                press,
                correct=False,
                until=Contact(hand=_HAND, direction=(0.0, 0.0, -1.0), force=PRESS_SENSED, hold=0.1),
            ),
        ]
        line_time = (y1 - y0) / WIPE_SPEED
        y_end = y0

        def in_contact(name: str, duration: float, x: float, y: float) -> Segment:
            """A wipe step sliding on the table to contact point (x, y)."""
            return Segment(
                name,
                duration,
                palm_at(x, y, z_wipe),
                rot_at(y),
                self.expert_of("wipe"),
                press,
                blend=0.0 if self.expert_of("wipe") == self.expert_of("press") else 0.4,
                correct=False,
                phase="wipe",
            )

        for k, x in enumerate(xs):
            ya, yb = (y0, y1) if k % 2 == 0 else (y1, y0)
            y_end = yb
            if k > 0:
                segs.append(in_contact(f"shift_{k}", 0.6, x, ya))
            segs.append(in_contact(f"wipe_{k}", line_time, x, yb))
        segs.append(
            Segment(
                "lift",
                1.5,
                palm_at(xs[-1], y_end, HOVER),
                rot_at(y_end),
                self.expert_of("lift"),
                press,
            )
        )
        return segs
