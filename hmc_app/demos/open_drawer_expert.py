"""Scripted expert for Open Drawer: drop the right hand into the handle slot, pull it open.

Perception (privileged, noisy): the cabinet's pose offsets (front x, y and the handle
height with `PERCEPTION_NOISE` per axis; yaw with `YAW_NOISE`). Waypoints are placed in the
*estimated* cabinet frame (+x into the cabinet, the slot between the drawer front and the
bar's inner face at x in [-SLOT_DEPTH, 0]) and mapped to the pelvis frame.

Script (phases; multi's expert in brackets):

1. ``raise`` [position]: free space, the hand as it started, up to `RAISE_BELOW` below the
   height over the bar and `RAISE_FRONT` in front of the slot, clear of the cabinet; ends
   once within `RAISE_TOLERANCE`.
2. ``reach`` [joint impedance on the IK's joint targets, half the stiff gains, gravity
   compensated]: the hand pitches fingers-down and moves over the slot, `CLEARANCE` above
   the bar. Near the cabinet, at the edge of the fingers-down workspace, the stiff position
   expert follows the IK's compromise into the drawer front (over 150 N); a compliant joint
   space brushes it. Ends once within `REACH_TOLERANCE`.
3. ``insert`` [Cartesian impedance, `INSERT_STIFFNESS` = 150 N/m, soft rotation]: down
   into the slot while circling its centre, so a hand that lands on the bar's or the
   standoffs' edge slides off them into the 9 x 11 cm slot instead of ramming them; ends
   once the palm has come down so far that the fingertips are `IN_SLOT_BELOW_BAR` below the
   bar's bottom edge (the hand is in the slot, not sitting on an edge).
4. ``hook`` [the insertion's profile]: toward the robot until the palm feels the bar's inner
   face (`HOOK_FORCE` toward the robot, or `HOOK_TIMEOUT`).
5. ``unlatch`` [Cartesian impedance stiff along the pull, `PULL_STIFFNESS` = 1500 N/m: the
   27 N that break the latch cost 2 cm of lag, and the preload it releases accelerates the
   drawer to well under 1 m/s; soft across it (200-400 N/m, 5 N m/rad)]: the arm alone
   draws the palm back `UNLATCH_TRAVEL` = 5 cm; ends once the palm has come back
   `UNLATCHED` = 2 cm from where it first pulled on the bar (the drawer past its 1 cm
   latch; a hand the hook left short of the bar first travels to it, and that travel does
   not count). If that is not sensed within
   `UNLATCH_TIMEOUT` the operator gives up (`Segment.give_up`): the base does not step
   back with the hand hooked on a drawer that is still latched, which would load the arm
   and the robot's balance with whatever the latch holds.
6. ``pull`` [the same]: the rest of the `PULL` = 0.30 m, the base stepping back.
7. ``release`` [the same]: hold.

Every kind's operator moves the hand the same way (the same waypoints, the same 5 cm of
unlatching travel); the kinds differ only in the controller. The position kind runs every
phase on the position expert (the G1's joint gains, `STIFF_KP`); the compliant kind on
the one soft Cartesian impedance (`COMPLIANT_STIFFNESS` = 400 N/m on every axis). Along
the pull, in the hooked posture, both are springs of roughly 400 N/m at the palm (the
position expert's 5 cm of unlatching lag pulls about 20 N, measured), short of the 27 N
that break the latch: a soft pull cannot break it, which is what the unlatch phase's
stiff Cartesian profile is for.

"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from hmc_app.control import CartesianImpedanceProfile, ControlTargets, ExpertProfiles, JointImpedanceProfile
from hmc_app.control.position_controller import STIFF_KD, STIFF_KP
from hmc_app.demos.scripted_expert import Phase, ScriptedExpert, Segment
from hmc_app.demos.triggers import Arrived, Contact, Moved
from hmc_app.session import ControlSession
from hmc_app.sim.tasks.open_drawer import HANDLE_BAR_HEIGHT, HANDLE_HEIGHT, NOMINAL_FRONT_X, NOMINAL_Y, SLOT_DEPTH

__all__ = [
    "OpenDrawerExpert",
    "CLEARANCE",
    "INSERT_STIFFNESS",
    "PULL",
    "PULL_SPEED",
    "PULL_STIFFNESS",
    "REACH_TOLERANCE",
    "RAISE_FRONT",
    "RAISE_BELOW",
    "RAISE_TOLERANCE",
    "IN_SLOT_BELOW_BAR",
    "HOOK_FORCE",
    "HOOK_TIMEOUT",
    "UNLATCH_TRAVEL",
    "UNLATCHED",
    "UNLATCH_TIMEOUT",
]

CLEARANCE = 0.04  # [m], hand capsule's lowest point above the bar top before the descent
INSERT_STIFFNESS = 150.0  # [N/m]
PULL = 0.30  # [m]
#: Part of the pull made by the base stepping back (whole-body command vx < 0): the
#: crouched robot's thighs stand about 20 cm from the drawer front (less for the unseen
#: cabinets placed nearer), so a drawer pulled 20 cm by the arm alone runs into them; with
#: 22 cm of the 30 cm by the base the drawer front still hit the right thigh at 0.198 m
#: opening in 2 of 15 unseen episodes. The arm makes the other 2 cm.
BASE_RETREAT = 0.28  # [m]
PULL_SPEED = 0.1  # [m/s]
PULL_STIFFNESS = 1500.0  # [N/m], along the pull
#: Insertion search: the target circles the slot centre (radius [m], points per circle)
#: while it descends, as a teleoperator wiggles a hand into a tight slot. With compliance
#: the hand slides off an edge into the slot; a stiff hand rams the edges instead.
SEARCH_RADIUS = 0.012
#: The descent aims this much off the slot's centre toward the drawer front [m]: the front
#: panel rises 8.5 cm above the bar, so a hand that lands on that side slides down its face
#: into the slot, while one that lands on the bar's side sits on the bar and, pulled, slips
#: over it.
SLOT_BIAS = 0.01
SEARCH_POINTS = 8
#: The raise brings the palm this far [m] in front of the slot (toward the robot) and this
#: much [m] below the height over the bar, the hand still as it started (fingers forward),
#: and ends once it is within RAISE_TOLERANCE [m] of there.
RAISE_FRONT = 0.15
RAISE_BELOW = 0.03
RAISE_TOLERANCE = 0.03
#: The reach ends once the palm is within this [m] of its target over the slot.
REACH_TOLERANCE = 0.02
#: The insertion ends once the palm has come down far enough (measured from where the
#: descent began) that the fingertips are this much [m] below the bar's bottom edge: the
#: hand is in the slot, not sitting on an edge (on the bar's top the fingertips stay above it).
IN_SLOT_BELOW_BAR = 0.02
#: The hook ends once the palm feels the bar's inner face: an estimated pull of this [N]
#: toward the robot (the insertion's soft spring gives about 4 N there).
HOOK_FORCE = 2.0
HOOK_TIMEOUT = 1.5  # [s]
#: The unlatching pull: the arm alone draws the palm back by UNLATCH_TRAVEL [m]; it ends once
#: the palm has come back UNLATCHED [m] from where it first pulled on the bar (the drawer past
#: its 1 cm latch); if that is not sensed within UNLATCH_TIMEOUT [s] the operator gives up.
UNLATCH_TRAVEL = 0.05
UNLATCHED = 0.02
UNLATCH_TIMEOUT = 3.0
_PULL_ROT = 5.0  # [N m/rad]
_HAND = 1  # right
_REACH_BELOW_PALM = 0.07 + 0.035  # [m], hand capsule's far end (plus radius) beyond the palm site
_INSERT_PALM_Z = HANDLE_HEIGHT + 0.005  # [m], palm height in the slot (world)
#: Impedance kinds: the pull's palm target sits this much below the hook height [m], so the
#: pull profile's soft vertical spring (400 N/m) presses the hand down about 6 N instead of
#: letting the bar's pull push it up and over the bar (the hand slipped out in 2 of 15
#: unseen episodes without it). The position kind keeps the hook height (rigid, it cannot
#: be pushed up).
PULL_PRESS_DOWN = 0.015


def _fingers_down(rot: np.ndarray) -> np.ndarray:
    """The palm rotation turned (by the smallest rotation) so its x axis points down."""
    x = rot[:, 0]
    down = np.array([0.0, 0.0, -1.0])
    axis = np.cross(x, down)
    s = np.linalg.norm(axis)
    angle = np.arctan2(s, float(x @ down))
    if s < 1e-9:
        return rot.copy()
    return pin.exp3(axis / s * angle) @ rot


class OpenDrawerExpert(ScriptedExpert):
    task_name = "open_drawer"
    PHASES = (
        Phase("raise", "position", "free space: the hand up in front of the drawer, clear of the cabinet"),
        Phase("reach", "joint_impedance", "free-space reach: fingers down, over the slot, CLEARANCE above the bar"),
        Phase("insert", "cartesian_impedance", "down into the slot, circling its centre, compliant on the edges"),
        Phase("hook", "cartesian_impedance", "toward the robot until the hand rests on the bar's inner face"),
        Phase("unlatch", "cartesian_impedance", "pull, stiff along the drawer, until it comes out past the latch"),
        Phase("pull", "cartesian_impedance", "the rest of the pull, the base stepping back"),
        Phase("release", "cartesian_impedance", "hold the open drawer"),
    )

    def perceive(self, session: ControlSession) -> dict:
        p = session.sim.task.params
        n = self.noise(3)
        yaw = p.yaw + self.yaw_noise()
        front = np.array([NOMINAL_FRONT_X + p.dx + n[0], NOMINAL_Y + p.dy + n[1], 0.0])
        return {"front_world": front, "yaw": float(yaw), "handle_z": HANDLE_HEIGHT + float(n[2])}

    def _world(self, point_cabinet) -> np.ndarray:
        e = self.estimate
        c, s = np.cos(e["yaw"]), np.sin(e["yaw"])
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return e["front_world"] + rz @ np.asarray(point_cabinet, dtype=float)

    def script(self, session: ControlSession, start: ControlTargets) -> list[Segment]:
        e = self.estimate
        rot = start.palm_rotation.copy()
        rot[_HAND] = _fingers_down(rot[_HAND])
        left = start.palm_position[0].copy()
        dz = e["handle_z"] - HANDLE_HEIGHT
        slot_x = -SLOT_DEPTH / 2 + SLOT_BIAS
        hook_x = -SLOT_DEPTH + 0.035 + 0.004  # hand capsule against the bar's inner face

        def palm(x_c: float, z_world: float, dy: float = 0.0) -> np.ndarray:
            out = np.array([left, np.zeros(3)])
            out[_HAND] = self.world_to_pelvis(session, self._world([x_c, dy, z_world + dz]))
            return out

        above_z = HANDLE_HEIGHT + HANDLE_BAR_HEIGHT / 2 + CLEARANCE + _REACH_BELOW_PALM
        k = np.array([INSERT_STIFFNESS] * 3 + [3.0] * 3)
        soft = CartesianImpedanceProfile(
            stiffness=np.tile(k, (2, 1)),
            damping=np.tile(2.0 * np.sqrt(k * np.array([1, 1, 1, 0.01, 0.01, 0.01])), (2, 1)),
        )
        reach = ExpertProfiles(
            cartesian_impedance=CartesianImpedanceProfile.uniform(400.0, 10.0),
            joint_impedance=JointImpedanceProfile(stiffness=0.5 * STIFF_KP, damping=0.7 * STIFF_KD),
        )
        insert = ExpertProfiles(cartesian_impedance=soft)
        # Stiff along the pull (pelvis x, the drawer's axis within the 12 deg of cabinet yaw),
        # soft across it and in rotation, so a pull a few degrees off the drawer's axis does
        # not wedge the hand against the standoffs.
        kp = np.array([PULL_STIFFNESS, 200.0, 400.0, _PULL_ROT, _PULL_ROT, _PULL_ROT])
        stiff = CartesianImpedanceProfile(
            stiffness=np.tile(kp, (2, 1)),
            damping=np.tile(2.0 * np.sqrt(kp * np.array([2, 1, 1, 0.01, 0.01, 0.01])), (2, 1)),
        )
        pulling = ExpertProfiles(cartesian_impedance=stiff)
        pull_time = PULL / PULL_SPEED
        # Pelvis-frame palm targets move with the base: stepping back pulls the drawer too.
        crouch = session.sim.task.initial_whole_body()
        retreat = dataclasses.replace(crouch, vx=-BASE_RETREAT / pull_time)
        unlatch_x = hook_x - UNLATCH_TRAVEL
        pull_end = hook_x - (PULL - BASE_RETREAT)
        # A rigid position hand cannot be pushed up and over the bar: it keeps the hook height.
        press_down = {"position": 0.0}

        def pull_z(phase: str) -> float:
            return _INSERT_PALM_Z - press_down.get(self.expert_of(phase), PULL_PRESS_DOWN)

        reach_expert = self.expert_of("reach")
        insert_expert = self.expert_of("insert")
        in_slot_palm_z = HANDLE_HEIGHT - HANDLE_BAR_HEIGHT / 2 - IN_SLOT_BELOW_BAR + _REACH_BELOW_PALM
        in_slot = Moved(hand=_HAND, direction=(0.0, 0.0, -1.0), distance=above_z - in_slot_palm_z, hold=0.1)
        return [
            Segment(
                "raise",
                1.2,
                palm(slot_x - RAISE_FRONT, above_z - RAISE_BELOW),
                start.palm_rotation,
                self.expert_of("raise"),
                reach,
                until=Arrived(hand=_HAND, tolerance=RAISE_TOLERANCE),
            ),
            Segment(
                "reach",
                1.5,
                palm(slot_x, above_z),
                rot,
                reach_expert,
                reach,
                until=Arrived(hand=_HAND, tolerance=REACH_TOLERANCE),
            ),
            *[
                Segment(
                    f"insert_{k}",
                    2.0 / SEARCH_POINTS,
                    palm(
                        slot_x + SEARCH_RADIUS * np.cos(a),
                        _INSERT_PALM_Z + (above_z - _INSERT_PALM_Z) * (1 - (k + 1) / SEARCH_POINTS),
                        dy=SEARCH_RADIUS * np.sin(a),
                    ),
                    rot,
                    insert_expert,
                    insert,
                    correct=False,
                    phase="insert",
                    until=in_slot,
                )
                for k, a in enumerate(np.linspace(0, 2 * np.pi, SEARCH_POINTS, endpoint=False))
            ],
            Segment(
                "insert", 0.5, palm(slot_x, _INSERT_PALM_Z), rot, insert_expert, insert, correct=False, until=in_slot
            ),
            Segment(
                "hook",
                0.8,
                palm(hook_x, _INSERT_PALM_Z),
                rot,
                self.expert_of("hook"),
                insert,
                correct=False,
                until=Contact(hand=_HAND, direction=(-1.0, 0.0, 0.0), force=HOOK_FORCE, hold=0.1),
                timeout=HOOK_TIMEOUT,
            ),
            Segment(
                "unlatch",
                UNLATCH_TRAVEL / PULL_SPEED,
                palm(unlatch_x, pull_z("unlatch")),
                rot,
                self.expert_of("unlatch"),
                pulling,
                correct=False,
                until=Moved(hand=_HAND, direction=(-1.0, 0.0, 0.0), distance=UNLATCHED, from_load=True),
                timeout=UNLATCH_TIMEOUT,
                give_up=True,
            ),
            Segment(
                "pull",
                pull_time,
                palm(pull_end, pull_z("pull")),
                rot,
                self.expert_of("pull"),
                pulling,
                correct=False,
                whole_body=retreat,
            ),
            Segment(
                "release",
                1.0,
                palm(pull_end, pull_z("pull")),
                rot,
                self.expert_of("release"),
                pulling,
                correct=False,
                whole_body=crouch,
            ),
        ]
