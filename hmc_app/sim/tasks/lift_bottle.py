"""Lift Bottle with Both Hands: squeeze a bottle between the two bare hands and lift it.

The paper's task (Experiments, "Lift Bottle with Both Hands"): the G1 has no grippers, so
the bottle is held by friction alone, between the hand capsules pressed against its sides.
Success is the bottle lifted 10 cm above the table and held steadily for 3 s.

Scene (world frame: floor z = 0, pelvis at x = y = 0 facing +x; lengths in [m]):

* ``table``: a fixed table, top ``TABLE_TOP_HEIGHT`` = 0.65 m above the floor, top slab
  spanning x in [0.15, 0.75], y in [-0.40, 0.40], on four legs (room for the knees).
* ``bottle``: a free-joint solid cylinder of height ``BOTTLE_HEIGHT`` = 0.20 m standing
  upright on the table at about (0.25, 0) (plus a little position noise), so its middle is
  0.75 m high, about 0.39 m from either shoulder: inside the arms' reach with both hands on
  its sides, and still inside it 12 cm higher.

Contact physics (MuJoCo terms): the bottle geom has ``condim`` 4 (tangential plus torsional
friction), so a two-point squeeze resists the bottle spinning about the line between the
palms, and a ``priority`` above the hands' (`TASK_SURFACE_PRIORITY`), so its own friction,
condim and MuJoCo's default contact impedance are used for every contact it makes (the
robot's capsules have friction 1.0, which would otherwise win the max-mixing, and the hands'
soft skin, `HAND_SKIN_SOLIMP`, would otherwise soften the squeeze).
The scene uses elliptic friction cones; this task raises ``option.impratio`` to
``IMPRATIO`` = 10 so that a squeezed bottle does not creep down the palms (with the
default 1 it slid ~5 mm/s at twice the needed squeeze).

Physical parameters drawn per episode (`LiftBottleParams`, seeded by the task's `rng`):

==============  =====================  ==================================================
parameter       seen                   unseen (outside seen, both sides)
==============  =====================  ==================================================
radius [m]      [0.035, 0.045]         [0.028, 0.032] or [0.048, 0.055]
mass [kg]       [0.30, 0.60]           [0.15, 0.25] or [0.65, 0.80]
friction [-]    [0.60, 0.90]           [0.40, 0.52] or [0.98, 1.10]
==============  =====================  ==================================================

plus bottle position noise of up to ``POSITION_NOISE`` = 1 cm in x and y (both sets).

Holding the bottle needs a squeeze (the sum of both palms' normal forces) of at least
``m g / mu``: 3.3 N to 9.8 N over the seen set, up to 20 N in the worst unseen case. A
plastic bottle crushes at ``CRUSH_LIMIT`` = 60 N of squeeze, so a compliant squeeze of
5-20 N per hand holds it. A position controller's squeeze is its Cartesian stiffness
times the target error, which nobody controls to a few newtons: a target a few
centimetres inside the bottle pushes tens of newtons (with the simulator's default hold
gains tripled, 3 cm inside gave ~25 N; stiffer gains or deeper targets pass 60 N), one a
few centimetres short leaves the bottle loose (it slips).

Outcome (`status`), from simulator ground truth:

* success: the bottle's lowest point at least ``LIFT_SUCCESS_HEIGHT`` = 0.10 m above the
  table top continuously for ``HOLD_DURATION`` = 3 s (once reached it stays reached);
* failure ``"dropped"``: after being lifted more than ``LIFT_STARTED_HEIGHT`` = 3 cm it is
  back within 1 cm of the table top (or below it); or it tilts more than 60 deg from
  upright (tipped over); or its centre leaves the table top's footprint below the top
  (fell off the table);
* failure ``"crushed"``: the squeeze force, low-pass filtered with a 20 ms time constant
  (so a contact transient of one or two steps does not count), exceeds ``CRUSH_LIMIT``.

Stages: ``contact_left``, ``contact_right``, ``contact_both`` (both hands touching the
bottle at once), ``lifted`` (lowest point > 3 cm above the table), ``held`` (the success
height reached, the 3 s clock running or done). Metrics: ``bottle_height`` (lowest point
above the table top [m]), ``squeeze_force`` and ``squeeze_force_filtered`` [N],
``hold_time`` [s], ``tilt`` [rad].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import mujoco
import numpy as np

from hmc_app.errors import UnknownNameError
from hmc_app.robot.g1_description import TASK_SURFACE_PRIORITY
from hmc_app.sim.contacts import ContactTable
from hmc_app.sim.tasks.task import VARIATIONS, Task, TaskContext, TaskStatus

__all__ = [
    "LiftBottle",
    "LiftBottleParams",
    "TABLE_TOP_HEIGHT",
    "TABLE_TOP_X",
    "TABLE_TOP_Y",
    "BOTTLE_HEIGHT",
    "BOTTLE_XY",
    "POSITION_NOISE",
    "SEEN_RANGES",
    "UNSEEN_RANGES",
    "CRUSH_LIMIT",
    "CRUSH_FILTER_TIMECONST",
    "LIFT_SUCCESS_HEIGHT",
    "LIFT_STARTED_HEIGHT",
    "DROPPED_HEIGHT",
    "TIPPED_ANGLE",
    "HOLD_DURATION",
    "PREGRASP_POSTURE",
    "IMPRATIO",
]

# -- scene geometry [m] ------------------------------------------------------------------
TABLE_TOP_HEIGHT = 0.65
#: Extent of the table top in x and y [m] (front edge 0.15 m ahead of the pelvis: clear of
#: the knees and pelvis, close enough that the bottle is within the arms' reach).
TABLE_TOP_X = (0.15, 0.75)
TABLE_TOP_Y = (-0.40, 0.40)
_TABLE_THICKNESS = 0.04
_TABLE_LEG_HALF = 0.025
BOTTLE_HEIGHT = 0.20
#: Nominal bottle position on the table (x, y) [m]; noise is added per episode.
BOTTLE_XY = (0.25, 0.0)
#: Largest bottle position noise in x and y [m] (uniform in [-noise, +noise]).
POSITION_NOISE = 0.01

# -- randomized physical parameters --------------------------------------------------------
#: Seen set: ranges (lo, hi) of bottle radius [m], mass [kg] and sliding friction [-].
SEEN_RANGES: dict[str, tuple[float, float]] = {
    "radius": (0.035, 0.045),
    "mass": (0.30, 0.60),
    "friction": (0.60, 0.90),
}
#: Unseen set: for each parameter a low and a high band, both outside the seen range, so
#: an unseen bottle is never a seen one. One band per parameter is picked per episode.
UNSEEN_RANGES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "radius": ((0.028, 0.032), (0.048, 0.055)),
    "mass": ((0.15, 0.25), (0.65, 0.80)),
    "friction": ((0.40, 0.52), (0.98, 1.10)),
}
#: Torsional friction of the bottle's contacts [m] (condim 4): resists the bottle spinning
#: about the contact normal, i.e. pivoting between the two palms.
_TORSIONAL_FRICTION = 0.01
_ROLLING_FRICTION = 0.0001
#: MuJoCo `option.impratio` this scene sets (ratio of frictional to normal constraint
#: impedance); see `LiftBottle.build`.
IMPRATIO = 10.0

# -- outcome thresholds -------------------------------------------------------------------
#: Squeeze (sum of the robot's normal forces on the bottle) that crushes it [N].
CRUSH_LIMIT = 60.0
#: Time constant of the low-pass filter on the squeeze before the crush check [s].
CRUSH_FILTER_TIMECONST = 0.02
#: Lowest point of the bottle above the table top for success [m].
LIFT_SUCCESS_HEIGHT = 0.10
#: Height above the table top past which the bottle counts as lifted [m].
LIFT_STARTED_HEIGHT = 0.03
#: A lifted bottle whose lowest point is back below this height above the table top [m]
#: has been dropped.
DROPPED_HEIGHT = 0.01
#: Tilt from upright past which the bottle has tipped over [rad].
TIPPED_ANGLE = np.deg2rad(60.0)
#: Time the bottle must stay at the success height [s].
HOLD_DURATION = 3.0

#: Pre-grasp: forearms forward, the hand capsules' centres at (0.25, +-0.11, 0.75) (the
#: nominal bottle's mid-height, 3 cm outside the sides of a 0.045 m bottle) with their axes
#: in vertical x-z planes, parallel to the bottle's sides (pointing forward, 16 deg down).
#: Joint angles [rad] found offline by damped least-squares IK (mujoco.mj_jac at the
#: capsule centre; the elbows pushed out in the null space to clear the torso capsule).
#: Under the default hold gains the hands sag about 2 cm from it.
PREGRASP_POSTURE: Mapping[str, float] = MappingProxyType(
    {
        "left_shoulder_pitch_joint": 0.0582,
        "left_shoulder_roll_joint": 0.1566,
        "left_shoulder_yaw_joint": -0.5541,
        "left_elbow_joint": 0.3619,
        "left_wrist_roll_joint": -0.0021,
        "left_wrist_pitch_joint": -0.1094,
        "left_wrist_yaw_joint": 0.7334,
        "right_shoulder_pitch_joint": 0.0582,
        "right_shoulder_roll_joint": -0.1566,
        "right_shoulder_yaw_joint": 0.5541,
        "right_elbow_joint": 0.3619,
        "right_wrist_roll_joint": 0.0021,
        "right_wrist_pitch_joint": -0.1094,
        "right_wrist_yaw_joint": -0.7334,
    }
)


@dataclass(frozen=True)
class LiftBottleParams:
    """One episode's bottle: radius [m], mass [kg], sliding friction coefficient [-] and
    its position (x, y) on the table [m]."""

    radius: float
    mass: float
    friction: float
    x: float
    y: float


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


class LiftBottle(Task):
    """Lift a bottle off a table between the two bare hands and hold it 10 cm up for 3 s."""

    name = "lift_bottle"
    time_limit = 25.0

    # -- parameters ------------------------------------------------------------------
    def sample_params(self, rng: np.random.Generator, variation: str) -> LiftBottleParams:
        if variation == "seen":
            values = {k: _uniform(rng, r) for k, r in SEEN_RANGES.items()}
        elif variation == "unseen":
            values = {k: _uniform(rng, bands[int(rng.integers(2))]) for k, bands in UNSEEN_RANGES.items()}
        else:
            raise UnknownNameError(f"unknown variation {variation!r}; valid: {', '.join(VARIATIONS)}")
        dx, dy = rng.uniform(-POSITION_NOISE, POSITION_NOISE, size=2)
        return LiftBottleParams(x=BOTTLE_XY[0] + float(dx), y=BOTTLE_XY[1] + float(dy), **values)

    # -- scene -----------------------------------------------------------------------
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.params
        world = spec.worldbody
        # A friction-only grasp under elliptic cones with impratio 1 creeps: the squeezed
        # bottle slid down the palms at ~5 mm/s with twice the needed squeeze. A ratio of
        # 10 makes friction ~10x stiffer than the normal direction, and the grasp holds.
        spec.option.impratio = IMPRATIO
        table = world.add_body()
        table.name = "table"
        cx, cy = (TABLE_TOP_X[0] + TABLE_TOP_X[1]) / 2, (TABLE_TOP_Y[0] + TABLE_TOP_Y[1]) / 2
        hx, hy = (TABLE_TOP_X[1] - TABLE_TOP_X[0]) / 2, (TABLE_TOP_Y[1] - TABLE_TOP_Y[0]) / 2
        table.pos = [cx, cy, 0.0]
        top = table.add_geom()
        top.name = "table_top"
        top.type = mujoco.mjtGeom.mjGEOM_BOX
        top.size = [hx, hy, _TABLE_THICKNESS / 2]
        top.pos = [0, 0, TABLE_TOP_HEIGHT - _TABLE_THICKNESS / 2]
        top.rgba = [0.55, 0.4, 0.28, 1]
        top.friction = [0.8, 0.005, 0.0001]
        leg_h = (TABLE_TOP_HEIGHT - _TABLE_THICKNESS) / 2
        for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
            leg = table.add_geom()
            leg.name = f"table_leg{i}"
            leg.type = mujoco.mjtGeom.mjGEOM_BOX
            leg.size = [_TABLE_LEG_HALF, _TABLE_LEG_HALF, leg_h]
            leg.pos = [sx * (hx - 2 * _TABLE_LEG_HALF), sy * (hy - 2 * _TABLE_LEG_HALF), leg_h]
            leg.rgba = [0.45, 0.32, 0.22, 1]

        bottle = world.add_body()
        bottle.name = "bottle"
        bottle.pos = [p.x, p.y, TABLE_TOP_HEIGHT + BOTTLE_HEIGHT / 2]
        joint = bottle.add_freejoint()
        joint.name = "bottle_joint"
        g = bottle.add_geom()
        g.name = "bottle_geom"
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        g.size = [p.radius, BOTTLE_HEIGHT / 2, 0]
        g.mass = p.mass  # solid-cylinder inertia for this mass (a full bottle of water)
        g.friction = [p.friction, _TORSIONAL_FRICTION, _ROLLING_FRICTION]
        g.condim = 4
        g.priority = TASK_SURFACE_PRIORITY
        g.rgba = [0.3, 0.6, 0.9, 0.85]

    def bind(self, model: mujoco.MjModel) -> None:
        self._bottle_body = model.body("bottle").id
        self._bottle_geom = model.geom("bottle_geom").id
        self._is_bottle_geom = np.arange(model.ngeom) == self._bottle_geom
        jnt = model.joint("bottle_joint")
        self._qadr = int(jnt.qposadr[0])
        self._dadr = int(jnt.dofadr[0])
        root = model.body("pelvis").id
        robot_bodies = {b for b in range(model.nbody) if model.body_rootid[b] == root}
        self._robot_geom = np.array([model.geom_bodyid[g] in robot_bodies for g in range(model.ngeom)])
        # A hand is everything from the wrist roll link out (wrist and hand capsules).
        self._hand_geom = {}
        for side in ("left", "right"):
            hand = model.body(f"{side}_wrist_roll_link").id
            bodies = {b for b in range(model.nbody) if self._in_subtree(model, b, hand)}
            self._hand_geom[side] = np.array([model.geom_bodyid[g] in bodies for g in range(model.ngeom)])

    @staticmethod
    def _in_subtree(model: mujoco.MjModel, body: int, root: int) -> bool:
        while body > 0:
            if body == root:
                return True
            body = int(model.body_parentid[body])
        return False

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        p = self.params
        q = self._qadr
        data.qpos[q : q + 3] = [p.x, p.y, TABLE_TOP_HEIGHT + BOTTLE_HEIGHT / 2]
        data.qpos[q + 3 : q + 7] = [1, 0, 0, 0]
        data.qvel[self._dadr : self._dadr + 6] = 0.0
        self._max_height = 0.0
        self._hold_since: float | None = None
        self._hold_time = 0.0
        self._squeeze_filtered = 0.0
        self._success = False
        self._failure: str | None = None
        self._stages = {
            "contact_left": False,
            "contact_right": False,
            "contact_both": False,
            "lifted": False,
            "held": False,
        }
        self._last_time = 0.0

    # -- ground truth ----------------------------------------------------------------
    def _contacts(self, contacts: ContactTable) -> tuple[float, bool, bool]:
        """Squeeze force [N] (sum of the normal forces of robot-bottle contacts) and
        whether the left and right hands touch the bottle."""
        squeeze = contacts.normal_sum(self._robot_geom, self._is_bottle_geom)
        left = contacts.touches(self._hand_geom["left"], self._is_bottle_geom)  # a hand geom is a robot geom
        return squeeze, left, contacts.touches(self._hand_geom["right"], self._is_bottle_geom)

    def _pose(self, data: mujoco.MjData) -> tuple[float, float, np.ndarray]:
        """Lowest point of the bottle above the table top [m], tilt from upright [rad] and
        the centre's position [m]."""
        centre = data.xpos[self._bottle_body]
        axis_z = data.xmat[self._bottle_body].reshape(3, 3)[:, 2]
        cos_t = float(np.clip(abs(axis_z[2]), 0.0, 1.0))
        sin_t = float(np.sqrt(1.0 - cos_t**2))
        lowest = centre[2] - (BOTTLE_HEIGHT / 2 * cos_t + self.params.radius * sin_t)
        return float(lowest - TABLE_TOP_HEIGHT), float(np.arccos(cos_t)), centre.copy()

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> None:
        squeeze, left, right = self._contacts(ctx.contacts)
        dt = max(0.0, ctx.time - self._last_time)
        self._last_time = ctx.time
        alpha = dt / (CRUSH_FILTER_TIMECONST + dt) if dt > 0 else 0.0
        self._squeeze_filtered += alpha * (squeeze - self._squeeze_filtered)
        height, tilt, centre = self._pose(data)
        self._max_height = max(self._max_height, height)
        s = self._stages
        s["contact_left"] |= left
        s["contact_right"] |= right
        s["contact_both"] |= left and right
        s["lifted"] |= height > LIFT_STARTED_HEIGHT
        if self._success or self._failure is not None:
            return
        if self._squeeze_filtered > CRUSH_LIMIT:
            self._failure = "crushed"
            return
        on_table = TABLE_TOP_X[0] <= centre[0] <= TABLE_TOP_X[1] and TABLE_TOP_Y[0] <= centre[1] <= TABLE_TOP_Y[1]
        if (
            tilt > TIPPED_ANGLE
            or (not on_table and height < 0.0)
            or (self._max_height > LIFT_STARTED_HEIGHT and height < DROPPED_HEIGHT)
        ):
            self._failure = "dropped"
            return
        if height >= LIFT_SUCCESS_HEIGHT:
            s["held"] = True
            if self._hold_since is None:
                self._hold_since = ctx.time
            self._hold_time = ctx.time - self._hold_since
            if self._hold_time >= HOLD_DURATION - 1e-9:
                self._success = True
        else:
            self._hold_since = None
            self._hold_time = 0.0

    def status(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> TaskStatus:
        squeeze, _, _ = self._contacts(ctx.contacts)
        height, tilt, _ = self._pose(data)
        metrics = {
            "bottle_height": height,
            "squeeze_force": squeeze,
            "squeeze_force_filtered": self._squeeze_filtered,
            "hold_time": self._hold_time,
            "tilt": tilt,
        }
        return TaskStatus(self._success, self._failure, dict(self._stages), metrics)

    def initial_arm_posture(self) -> dict[str, float]:
        return dict(PREGRASP_POSTURE)
