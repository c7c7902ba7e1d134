"""Wipe Table: press the right palm on a table and slide it over marker traces to erase them.

The paper's first task (Experiments, "Wipe Table"): the robot wipes the table surface to
remove marker traces; it needs *appropriate force regulation*. Too little force leaves the
traces, too much (or a stiff position controller fighting the table) makes large unsafe
forces and overheats the arm motors.

Scene (world frame: floor z = 0, pelvis at x = y = 0 facing +x; lengths in [m])

* `table`: a fixed box top, `TABLE_DEPTH` x `TABLE_WIDTH` x `TABLE_THICKNESS`, near edge at
  x = `TABLE_NEAR_EDGE_X`, centred on y = 0, top at the episode's `table_height`; four
  collision legs `table_leg_<k>` at its corners, wide of the feet. The top's friction is
  `TABLE_FRICTION` (sliding 0.5, a wiping pad on a laminate table) and its geom
  `priority` is above the hands' (`TASK_SURFACE_PRIORITY`), so MuJoCo uses the table's
  friction and its default contact impedance for hand contacts instead of the robot
  capsules' 1.0 and the hands' soft skin.
* Marker traces: `MARKER_ROWS` x `MARKER_COLS` square cells of side `CELL_SIZE` on the top,
  centred on the episode's `region_center` (x, y). Each cell is a visual-only thin box
  geom `marker_<i>` (contype = conaffinity = 0, i = row * MARKER_COLS + col, rows along +x,
  columns along +y) so a viewer can recolour erased ones; `WipeTable.erased[i]` says
  whether cell i is erased.

Erasing (checked every 2 ms control tick from simulator ground truth: `data.contact` and
`mujoco.mj_contactForce`)

* Only contacts between a hand collision capsule (`left_hand_collision`,
  `right_hand_collision`) and the `table` geom count.
* The hand's summed normal force on the table must lie in `ERASE_FORCE_BAND` = 5 .. 40 N
  (lighter touches only smear the ink; harder is outside a pad's working range), and the
  hand must slide: the speed of the hand at the contact point, tangential to the table
  top, at least `ERASE_MIN_SLIDE_SPEED` = 0.01 m/s. The force must have stayed in the band
  for `ERASE_MIN_TICKS` = 5 consecutive ticks (10 ms), so the force spike of a touch-down
  impact, which lasts a tick or two, does not rub ink off.
* Then every cell whose square lies within `WIPE_RADIUS` = 0.01 m of one of that hand's
  contact points is erased (the radius stands for the pad's contact patch, which a point
  contact model shrinks to a point).

Outcome

* success: at least `SUCCESS_FRACTION` = 90 % of the cells erased within `time_limit` = 40 s.
* failure `FAILURE_FORCE` ("excessive force"): the total force of all robot-table contacts
  above `EXCESSIVE_FORCE` = 80 N for `EXCESSIVE_FORCE_TICKS` = 10 consecutive ticks (20 ms),
  so a one-step impact spike does not count.
* failure `FAILURE_OVERHEAT` ("motor overheated"): any arm motor at or above
  `ctx.overheat_limit` (the paper's stiff policy overheated its motors on this task).
* stages: `contact` (a hand touched the table), `wiping_force` (a hand pressed within the
  band for `ERASE_MIN_TICKS`), `first_erased`, `half_erased`. metrics: `erased_fraction`,
  `normal_force` [N] (hand normal force now), `max_force` [N] (largest robot-table contact
  force so far), `slide_speed` [m/s], `max_arm_temperature` [deg C].

Variations (drawn from `self.rng`, so a seed fixes the scene)

* seen: `table_height` in `SEEN_TABLE_HEIGHT` = 0.60 .. 0.66 m; region centre x in
  `SEEN_REGION_X`, y in `SEEN_REGION_Y`.
* unseen: `table_height` in `UNSEEN_TABLE_HEIGHT`, about 3 cm below or above the seen
  range; region centre y in `UNSEEN_REGION_Y`, beside the seen band on either side, and x
  in `UNSEEN_REGION_X`. Height and lateral position are both disjoint from the seen sets.

Initial state: the whole-body command leans the torso forward (`INITIAL_WAIST_PITCH`) and
sets the pelvis height so the table top sits a fixed distance below the shoulders
(clipped to the stand-in's height range); the right arm holds the palm flat, pointing
+x, about 5 cm above the top near the region (joint angles from an offline numerical IK
with `mujoco.mj_jac` at the nominal table top 0.66 m).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np
from numba import njit

from hmc_app.errors import UnknownNameError
from hmc_app.robot.g1_constants import ARM_JOINTS
from hmc_app.robot.g1_description import TASK_SURFACE_PRIORITY
from hmc_app.sim.contacts import ContactTable
from hmc_app.sim.tasks.task import VARIATIONS, Task, TaskContext, TaskStatus
from hmc_app.sim.whole_body import BASE_HEIGHT_RANGE, WholeBodyCommand

__all__ = [
    "WipeTable",
    "WipeTableParams",
    "TABLE_GEOM",
    "HAND_GEOMS",
    "TABLE_NEAR_EDGE_X",
    "TABLE_DEPTH",
    "TABLE_WIDTH",
    "TABLE_THICKNESS",
    "TABLE_FRICTION",
    "MARKER_ROWS",
    "MARKER_COLS",
    "CELL_SIZE",
    "WIPE_RADIUS",
    "ERASE_FORCE_BAND",
    "ERASE_MIN_SLIDE_SPEED",
    "ERASE_MIN_TICKS",
    "EXCESSIVE_FORCE",
    "EXCESSIVE_FORCE_TICKS",
    "SUCCESS_FRACTION",
    "SEEN_TABLE_HEIGHT",
    "UNSEEN_TABLE_HEIGHT",
    "SEEN_REGION_X",
    "SEEN_REGION_Y",
    "UNSEEN_REGION_X",
    "UNSEEN_REGION_Y",
    "INITIAL_WAIST_PITCH",
    "FAILURE_FORCE",
    "FAILURE_OVERHEAT",
]

TABLE_GEOM = "table"
HAND_GEOMS: tuple[str, str] = ("left_hand_collision", "right_hand_collision")

#: Table top geometry [m]: near edge in front of the thighs, wide enough for both hands.
TABLE_NEAR_EDGE_X = 0.17
TABLE_DEPTH = 0.45
TABLE_WIDTH = 0.80
TABLE_THICKNESS = 0.04
#: MuJoCo geom friction (sliding, torsional [m], rolling [m]) of the table top.
TABLE_FRICTION = (0.5, 0.005, 0.0001)
_LEG_HALF = 0.02  # [m], half side of the square legs
_LEG_Y = 0.36  # [m], legs well outside the feet (|y| <~ 0.2)

#: Marker grid: rows along +x, columns along +y, square cells of CELL_SIZE [m].
MARKER_ROWS = 4
MARKER_COLS = 6
CELL_SIZE = 0.03
_MARKER_HALF_THICKNESS = 0.0005  # [m], visual only
#: Erasing footprint around a contact point [m] (the pad's contact patch).
WIPE_RADIUS = 0.01
#: Hand normal force that erases [N] and the least sliding speed [m/s].
ERASE_FORCE_BAND = (5.0, 40.0)
ERASE_MIN_SLIDE_SPEED = 0.01
#: Consecutive control ticks in the band before a contact erases (impacts are shorter).
ERASE_MIN_TICKS = 5
#: Total robot-table contact force that is a failure [N] when held this many ticks.
EXCESSIVE_FORCE = 80.0
EXCESSIVE_FORCE_TICKS = 10
SUCCESS_FRACTION = 0.9

#: Variation sets. Heights of the table top [m]; region centre (x, y) [m].
SEEN_TABLE_HEIGHT = (0.60, 0.66)
UNSEEN_TABLE_HEIGHT = ((0.57, 0.595), (0.665, 0.69))
SEEN_REGION_X = (0.25, 0.29)
SEEN_REGION_Y = (-0.22, -0.18)
UNSEEN_REGION_X = (0.23, 0.31)
UNSEEN_REGION_Y = ((-0.26, -0.23), (-0.17, -0.14))

#: Whole-body posture at reset: torso lean [rad]; pelvis height [m] at the nominal top,
#: moved with the table so the shoulders keep the same height above it.
INITIAL_WAIST_PITCH = 0.40
_NOMINAL_TOP = 0.66
_NOMINAL_BASE_HEIGHT = 0.76

#: Right arm joint angles [rad] that put the right palm flat (hand capsule horizontal,
#: pointing +x) at (0.27, -0.20) about 5 cm above the nominal top, with the waist pitch
#: above. From a damped least-squares IK on the capsule's two end points (mj_jac), run
#: offline; left arm stays at home (it hangs behind the table's near edge).
_RIGHT_ARM_POSTURE = {
    "right_shoulder_pitch_joint": 0.026,
    "right_shoulder_roll_joint": -0.096,
    "right_shoulder_yaw_joint": -0.035,
    "right_elbow_joint": 0.448,
    "right_wrist_roll_joint": 0.130,
    "right_wrist_pitch_joint": -0.867,
    "right_wrist_yaw_joint": -0.147,
}

FAILURE_FORCE = "excessive force"
FAILURE_OVERHEAT = "motor overheated"

_TOUCH_FORCE = 0.5  # [N], a hand contact lighter than this is not "contact" for the stage flag


@dataclass(frozen=True)
class WipeTableParams:
    """table_height: z of the table top [m]; region_center: (x, y) of the marker grid's
    centre on the top [m]."""

    table_height: float
    region_center: tuple[float, float]


def _uniform_from(rng: np.random.Generator, ranges: tuple[tuple[float, float], ...]) -> float:
    """One draw uniform over a union of disjoint intervals (weighted by their lengths)."""
    widths = np.array([hi - lo for lo, hi in ranges])
    k = int(rng.choice(len(ranges), p=widths / widths.sum()))
    lo, hi = ranges[k]
    return float(rng.uniform(lo, hi))


class WipeTable(Task):
    """Erase a grid of marker cells by pressing and sliding a palm on a table.

    After construction: `params` (`WipeTableParams`), `cell_centers` (N, 2) [m] in the
    `marker_<i>` order. After reset: `erased` (N,) bool, updated each tick."""

    name: ClassVar[str] = "wipe_table"
    time_limit: ClassVar[float] = 40.0

    def __init__(self, *, variation: str = "seen", seed: int = 0) -> None:
        super().__init__(variation=variation, seed=seed)
        p = self.params
        rows = (np.arange(MARKER_ROWS) - (MARKER_ROWS - 1) / 2) * CELL_SIZE + p.region_center[0]
        cols = (np.arange(MARKER_COLS) - (MARKER_COLS - 1) / 2) * CELL_SIZE + p.region_center[1]
        self.cell_centers = np.array([(x, y) for x in rows for y in cols])
        self.erased = np.zeros(len(self.cell_centers), dtype=bool)
        self._table_geom = -1
        self._is_table = np.zeros(0, dtype=bool)
        self._any_geom = np.zeros(0, dtype=bool)
        self._hand_geoms: tuple[int, int] = (-1, -1)
        self._arm_joints = ARM_JOINTS
        self._arm_index: np.ndarray | None = None  # arm joints' places in ctx.motor_temperature
        self._clear_state()

    # -- parameters --------------------------------------------------------------------
    def sample_params(self, rng: np.random.Generator, variation: str) -> WipeTableParams:
        if variation == "seen":
            height = float(rng.uniform(*SEEN_TABLE_HEIGHT))
            cx = float(rng.uniform(*SEEN_REGION_X))
            cy = float(rng.uniform(*SEEN_REGION_Y))
        elif variation == "unseen":
            height = _uniform_from(rng, UNSEEN_TABLE_HEIGHT)
            cx = float(rng.uniform(*UNSEEN_REGION_X))
            cy = _uniform_from(rng, UNSEEN_REGION_Y)
        else:
            raise UnknownNameError(f"unknown variation {variation!r}; valid: {', '.join(VARIATIONS)}")
        return WipeTableParams(table_height=height, region_center=(cx, cy))

    # -- scene -------------------------------------------------------------------------
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.params
        top = p.table_height
        table = spec.worldbody.add_body()
        table.name = "table"
        table.pos = [TABLE_NEAR_EDGE_X + TABLE_DEPTH / 2, 0.0, top - TABLE_THICKNESS / 2]

        g = table.add_geom()
        g.name = TABLE_GEOM
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = [TABLE_DEPTH / 2, TABLE_WIDTH / 2, TABLE_THICKNESS / 2]
        g.rgba = [0.93, 0.92, 0.88, 1.0]
        g.friction = list(TABLE_FRICTION)
        g.priority = TASK_SURFACE_PRIORITY  # its friction wins over the robot capsules' in hand contacts

        leg_len = top - TABLE_THICKNESS
        for k, (sx, sy) in enumerate(((-1, -1), (-1, 1), (1, -1), (1, 1))):
            leg = table.add_geom()
            leg.name = f"table_leg_{k}"
            leg.type = mujoco.mjtGeom.mjGEOM_BOX
            leg.size = [_LEG_HALF, _LEG_HALF, leg_len / 2]
            leg.pos = [sx * (TABLE_DEPTH / 2 - _LEG_HALF), sy * _LEG_Y, -TABLE_THICKNESS / 2 - leg_len / 2]
            leg.rgba = [0.45, 0.35, 0.25, 1.0]

        centre = np.array(table.pos)
        for i, (x, y) in enumerate(self.cell_centers):
            m = table.add_geom()
            m.name = f"marker_{i}"
            m.type = mujoco.mjtGeom.mjGEOM_BOX
            # Slightly smaller than the cell so the grid reads as cells in a viewer.
            m.size = [0.45 * CELL_SIZE, 0.45 * CELL_SIZE, _MARKER_HALF_THICKNESS]
            m.pos = [x - centre[0], y - centre[1], TABLE_THICKNESS / 2 + _MARKER_HALF_THICKNESS]
            m.rgba = [0.1, 0.2, 0.75, 1.0]
            m.contype = 0
            m.conaffinity = 0
            m.density = 0.0
            m.group = 1

    def bind(self, model: mujoco.MjModel) -> None:
        self._table_geom = model.geom(TABLE_GEOM).id
        self._is_table = np.arange(model.ngeom) == self._table_geom
        self._any_geom = np.ones(model.ngeom, dtype=bool)
        self._hand_geoms = tuple(model.geom(n).id for n in HAND_GEOMS)
        self._hand_bodies = tuple(int(model.geom_bodyid[g]) for g in self._hand_geoms)
        self.marker_geom_ids = np.array([model.geom(f"marker_{i}").id for i in range(len(self.cell_centers))])
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._is_hand = tuple(np.arange(model.ngeom) == g for g in self._hand_geoms)

    def _clear_state(self) -> None:
        self.erased[:] = False
        self.normal_force = 0.0  # [N], hand normal force on the table, summed over hands
        self.max_force = 0.0  # [N], largest total robot-table contact force so far
        self.slide_speed = 0.0  # [m/s], tangential hand speed at the contacts
        self.max_arm_temperature = 0.0  # [deg C]
        self._over_force_ticks = 0
        self._band_ticks = [0, 0]  # per hand (left, right): consecutive ticks in the band
        self._failure: str | None = None
        self._stages = {"contact": False, "wiping_force": False, "first_erased": False, "half_erased": False}

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self._clear_state()

    def initial_whole_body(self) -> WholeBodyCommand:
        lo, hi = BASE_HEIGHT_RANGE
        h = float(np.clip(_NOMINAL_BASE_HEIGHT + (self.params.table_height - _NOMINAL_TOP), lo, hi))
        return WholeBodyCommand(base_height=h, waist_pitch=INITIAL_WAIST_PITCH)

    def initial_arm_posture(self) -> dict[str, float]:
        return dict(_RIGHT_ARM_POSTURE)

    # -- ground truth ----------------------------------------------------------------
    def table_contacts(self, contacts: ContactTable) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Every contact of the table geom in `contacts` (the simulator's table of the
        current state): (other geom id, contact point [m], force in the contact frame
        (normal, tangential 1, tangential 2) [N])."""
        rows, _, signs = contacts.between(self._is_table, self._any_geom)
        geom, pos, force = contacts.geom, contacts.pos, contacts.force
        # side +1: the table is geom2, the other geom is geom1
        return [(int(geom[r, 0] if s > 0 else geom[r, 1]), pos[r].copy(), force[r].copy()) for r, s in zip(rows, signs)]

    def _contact_speed(self, model: mujoco.MjModel, data: mujoco.MjData, body: int, pos, rows) -> float:
        """The largest tangential speed [m/s] (in the table's plane, its normal +z) of `body`
        at the contact points `pos[rows]`: each point's velocity as a point of the body,
        v(p) = v(o) + w x (p - o), from one Jacobian at the body's origin o."""
        origin = data.xpos[body]
        mujoco.mj_jac(model, data, self._jacp, self._jacr, origin, body)
        return float(_max_tangential_speed(self._jacp @ data.qvel, self._jacr @ data.qvel, origin, pos, rows))

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> None:
        table = ctx.contacts
        total = table.magnitude_sum(self._is_table, self._any_geom)
        self.max_force = max(self.max_force, total)
        self._over_force_ticks = self._over_force_ticks + 1 if total > EXCESSIVE_FORCE else 0
        if self._failure is None and self._over_force_ticks >= EXCESSIVE_FORCE_TICKS:
            self._failure = FAILURE_FORCE

        hand_normal = 0.0
        speed = 0.0
        for h, body in enumerate(self._hand_bodies):
            rows = table.between(self._is_hand[h], self._is_table)[0]  # valid until the next hand's call
            if len(rows) == 0:
                self._band_ticks[h] = 0
                continue
            normal = table.normal_sum_of(rows)
            hand_normal += normal
            v = self._contact_speed(model, data, body, table.pos, rows)
            speed = max(speed, v)
            if normal >= _TOUCH_FORCE:
                self._stages["contact"] = True
            in_band = ERASE_FORCE_BAND[0] <= normal <= ERASE_FORCE_BAND[1]
            self._band_ticks[h] = self._band_ticks[h] + 1 if in_band else 0
            if self._band_ticks[h] >= ERASE_MIN_TICKS:
                self._stages["wiping_force"] = True
                if v >= ERASE_MIN_SLIDE_SPEED:
                    _erase_near_rows(self.cell_centers, table.pos, rows, CELL_SIZE / 2, WIPE_RADIUS, self.erased)
        self.normal_force = hand_normal
        self.slide_speed = speed

        arm_t = self._arm_temperature(ctx)
        self.max_arm_temperature = max(self.max_arm_temperature, arm_t)
        if self._failure is None and arm_t >= ctx.overheat_limit:
            self._failure = FAILURE_OVERHEAT

    def _arm_temperature(self, ctx: TaskContext) -> float:
        """Hottest arm motor [deg C]."""
        temps = ctx.motor_temperature
        if self._arm_index is None:
            self._arm_index = temps.indices(self._arm_joints)
        return float(temps.array()[self._arm_index].max())

    @property
    def erased_fraction(self) -> float:
        return float(self.erased.mean())

    def status(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> TaskStatus:
        failure = self._failure
        arm_t = self._arm_temperature(ctx)
        if failure is None and arm_t >= ctx.overheat_limit:
            failure = FAILURE_OVERHEAT  # also seen between ticks (e.g. a reading after reset)
        fraction = self.erased_fraction
        stages = dict(self._stages)
        stages["first_erased"] = bool(self.erased.any())
        stages["half_erased"] = fraction >= 0.5
        metrics = {
            "erased_fraction": fraction,
            "normal_force": self.normal_force,
            "max_force": self.max_force,
            "slide_speed": self.slide_speed,
            "max_arm_temperature": max(self.max_arm_temperature, arm_t),
        }
        return TaskStatus(
            success=failure is None and fraction >= SUCCESS_FRACTION, failure=failure, stages=stages, metrics=metrics
        )


@njit(cache=True)
def _max_tangential_speed(v_origin, omega, origin, pos, rows):
    """max over r in `rows` of |(v_origin + omega x (pos[r] - origin))_xy| [m/s]."""
    best = 0.0
    for r in rows:
        dx, dy, dz = pos[r, 0] - origin[0], pos[r, 1] - origin[1], pos[r, 2] - origin[2]
        vx = v_origin[0] + omega[1] * dz - omega[2] * dy
        vy = v_origin[1] + omega[2] * dx - omega[0] * dz
        best = max(best, np.hypot(vx, vy))
    return best


@njit(cache=True)
def _erase_near_rows(cells, pos, rows, half, radius, erased):
    """Mark erased every cell (centres (n, 2) [m], squares of half side `half`) whose square
    lies within `radius` [m] of a contact point `pos[r]` (r in `rows`), in the table's
    plane: the distance from a point to a square is hypot of max(|c - p| - half, 0) per axis."""
    for r in rows:
        px, py = pos[r, 0], pos[r, 1]
        for i in range(cells.shape[0]):
            dx = max(abs(cells[i, 0] - px) - half, 0.0)
            dy = max(abs(cells[i, 1] - py) - half, 0.0)
            if np.hypot(dx, dy) <= radius:
                erased[i] = True
