"""Open Drawer: crouch, insert the right hand into a narrow handle slot, break a magnetic
latch and pull the drawer open (paper, section Experiments, "Open Drawer").

Scene (all lengths in [m], masses in [kg], forces in [N])
---------------------------------------------------------
A fixed cabinet (static boxes, no joint) stands in front of the robot. Its frame, the
*cabinet frame*, sits on the floor at the centre of the carcass front plane, with +x
pointing into the cabinet (away from the robot at zero yaw) and +z up. At zero offsets it
is at world (`NOMINAL_FRONT_X`, `NOMINAL_Y`) = (0.43, -0.12), i.e. the handle is in front
of the right shoulder; the episode's yaw turns it about its vertical z axis through that
point, so yaw changes the handle's direction but not its position.

* Carcass `CABINET_SIZE` = 0.40 deep x 0.50 wide x 0.66 tall, panels 0.018 thick: a
  solid lower block up to z = 0.41, two sides, a back and a top around the drawer cavity.
* Drawer (body `drawer`): a front panel 0.02 thick spanning z in [0.415, 0.625], flush
  with the carcass front when closed, plus bottom, sides and back; `DRAWER_MASS` = 2.9
  (an empty wooden drawer) set per geom. It rides on the slide joint `drawer_slide`
  whose axis is -x of the cabinet frame: positive joint position is the opening, toward
  the robot. Range [0, `DRAWER_TRAVEL` = 0.35] (closed stop at 0, open stop at 0.35),
  damping `DRAWER_DAMPING` = 5 N s/m and friction loss `DRAWER_FRICTIONLOSS` = 2 N (ball
  runners). The drawer does not collide with the carcass (an exclude pair): the slide
  joint is the guide.
* Handle: a bar 0.02 deep (x) and `HANDLE_BAR_HEIGHT` = 0.04 tall (z) centred at
  `HANDLE_HEIGHT` = 0.52 above the floor, held off the drawer front by two standoffs.
  The slot between bar and drawer front is `SLOT_DEPTH` = 0.09 deep (x) and
  `SLOT_WIDTH` = 0.11 wide (y, between the standoffs): for the 0.07 diameter hand capsule
  that is 1 cm clearance front and back, 1-2 cm at the sides. The hand enters it from
  above, fingers down, hooks behind the bar and pulls toward the robot.
* Magnetic latch, applied in `before_step` as a generalized force on the slide joint
  (`data.qfrc_applied`), always toward closed::

      F_latch(q) = LATCH_FORCE * (1 - q / LATCH_RANGE)   for 0 <= q < LATCH_RANGE
      F_latch(q) = 0                                     for q >= LATCH_RANGE

  with `LATCH_FORCE` = 25 N and `LATCH_RANGE` = 0.01 m: 25 N holding it shut, fading
  linearly to 0 over the first centimetre of travel. With the 2 N friction loss a steady
  pull must exceed about 27 N to break it (the paper: "over 20 N"). A Cartesian impedance
  of 100 N/m with a few centimetres of error (a few newtons) cannot; a stiff pull can.

Variations (`sample_params`, uniform draws from `self.rng`)
-----------------------------------------------------------
Offsets of the cabinet from its nominal pose, x toward +x (away from the robot):

* seen:   |dx| <= 0.03, |dy| <= 0.03, |yaw| <= 5 deg (`SEEN_OFFSETS`);
* unseen: 0.04 <= |dx| <= 0.06, 0.04 <= |dy| <= 0.08, 7 <= |yaw| <= 12 deg
  (`UNSEEN_OFFSETS`), each with a random sign: every coordinate lies outside its seen
  range, so the two sets are disjoint.

Success, stages and failures (from ground truth)
-----------------------------------------------
* success: drawer opening (slide joint position) >= `SUCCESS_OPENING` = 0.20.
* stage `hand_inserted`: some point of the right hand collision capsule's axis segment
  (`right_hand_collision`: centre c, unit axis a, half-length h; the points c + t a for
  |t| <= h) lies inside the slot volume (in the drawer's frame: between the drawer front
  and the bar's inner face, between the standoffs, and from the bar's bottom to
  `SLOT_ENTRY_MARGIN` = 0.03 above its top); True once reached. The capsule, not the
  `right_palm` site, is what enters the slot: fingers down, its far end reaches 7 cm
  (plus its 3.5 cm radius) below the palm site, so a hand hooked in the slot can have its
  palm site above the volume. An axis point at the volume's top puts the capsule's surface
  0.5 cm below the bar's top, i.e. between bar and drawer front.
* stage `pulled`: opening > `PULLED_OPENING` = 0.02, twice the latch range, so the latch
  is broken for certain; True once reached.
* failure `excessive_contact_force`: the sum of the normal forces of all contacts between
  a robot geom and a cabinet or drawer geom (`mujoco.mj_contactForce`) exceeded
  `CONTACT_FORCE_LIMIT` = 150 N at any control tick: jamming or ramming the furniture.
  A normal-force sum (not the net force) is used so that a hand wedged between the bar
  and the drawer front, pushed from both sides, counts as a jam.
* failure `drawer_yanked`: drawer speed above `DRAWER_SPEED_LIMIT` = 1.0 m/s at any tick
  (people open drawers at 0.2-0.5 m/s; faster slams the drawer into its stop and throws
  its contents), the signature of a stiff pull whose preload is released by the latch.
* metrics: `opening` [m], `latch_force` [N] (now), `max_contact_force` [N] (episode
  maximum of the normal-force sum), `max_drawer_speed` [m/s], `contact_force` [N] (now).

Time limit 30 s.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import mujoco
import numpy as np

from hmc_app.errors import UnknownNameError
from hmc_app.sim.contacts import ContactTable
from hmc_app.sim.tasks.task import VARIATIONS, Task, TaskContext, TaskStatus
from hmc_app.sim.whole_body import WholeBodyCommand

__all__ = [
    "OpenDrawer",
    "OpenDrawerParams",
    "NOMINAL_FRONT_X",
    "NOMINAL_Y",
    "SEEN_OFFSETS",
    "UNSEEN_OFFSETS",
    "CABINET_SIZE",
    "DRAWER_MASS",
    "DRAWER_TRAVEL",
    "DRAWER_DAMPING",
    "DRAWER_FRICTIONLOSS",
    "HANDLE_HEIGHT",
    "HANDLE_BAR_HEIGHT",
    "SLOT_DEPTH",
    "SLOT_WIDTH",
    "SLOT_ENTRY_MARGIN",
    "LATCH_FORCE",
    "LATCH_RANGE",
    "SUCCESS_OPENING",
    "PULLED_OPENING",
    "CONTACT_FORCE_LIMIT",
    "DRAWER_SPEED_LIMIT",
    "latch_force",
]

# -- nominal placement [m] ---------------------------------------------------------------
#: World x of the cabinet's front plane (and of the drawer front when closed) at zero offset.
#: Far enough that the crouched robot's knees (front at x ~ 0.33) clear the carcass at every
#: offset, close enough that the handle slot is within the right arm's reach.
NOMINAL_FRONT_X = 0.43
#: World y of the drawer's (and handle's) centre line: in front of the right shoulder.
NOMINAL_Y = -0.12

#: Offset ranges (min |value|, max |value|): dx [m], dy [m], yaw [rad]. Seen: within the
#: box; unseen: outside it in every coordinate (random sign), hence disjoint from seen.
SEEN_OFFSETS = MappingProxyType({"dx": (0.0, 0.03), "dy": (0.0, 0.03), "yaw": (0.0, np.radians(5.0))})
UNSEEN_OFFSETS = MappingProxyType({"dx": (0.04, 0.06), "dy": (0.04, 0.08), "yaw": (np.radians(7.0), np.radians(12.0))})

# -- cabinet and drawer [m], [kg], [N], [N s/m] ------------------------------------------
#: Carcass depth (x), width (y), height (z).
CABINET_SIZE = (0.40, 0.50, 0.66)
_PANEL = 0.018
_CAVITY_BOTTOM = 0.41  # top of the solid lower block
_CAVITY_TOP = 0.64  # underside of the top panel
_DRAWER_Z = (0.415, 0.625)  # drawer front panel z range
_DRAWER_DEPTH = 0.36
_DRAWER_HALF_WIDTH = 0.228
_FRONT_THICKNESS = 0.02
#: Geom masses [kg] of the drawer's parts: front, bottom, each side, back, bar, each standoff.
_PART_MASS = MappingProxyType({"front": 1.0, "bottom": 0.6, "side": 0.35, "back": 0.3, "bar": 0.2, "standoff": 0.05})
DRAWER_MASS = (
    _PART_MASS["front"]
    + _PART_MASS["bottom"]
    + 2 * _PART_MASS["side"]
    + _PART_MASS["back"]
    + _PART_MASS["bar"]
    + 2 * _PART_MASS["standoff"]
)
DRAWER_TRAVEL = 0.35
DRAWER_DAMPING = 5.0
DRAWER_FRICTIONLOSS = 2.0

# -- handle [m] --------------------------------------------------------------------------
HANDLE_HEIGHT = 0.52
HANDLE_BAR_HEIGHT = 0.04
_BAR_DEPTH = 0.02
_STANDOFF_WIDTH = 0.015
#: Gap between drawer front and bar (x) and between the standoffs (y): the 0.07 m hand
#: capsule gets ~1 cm per side, so a position controller a few cm off jams on the edges.
SLOT_DEPTH = 0.09
SLOT_WIDTH = 0.11
#: The slot volume for `hand_inserted` reaches this far above the bar's top: with the hand
#: capsule's axis there, its surface (radius 0.035 m) is already below the bar's top.
SLOT_ENTRY_MARGIN = 0.03

# -- latch [N], [m] ----------------------------------------------------------------------
LATCH_FORCE = 25.0
LATCH_RANGE = 0.01

# -- checks ------------------------------------------------------------------------------
SUCCESS_OPENING = 0.20
PULLED_OPENING = 0.02
CONTACT_FORCE_LIMIT = 150.0
DRAWER_SPEED_LIMIT = 1.0

_HAND_GEOM = "right_hand_collision"
_WOOD = [0.62, 0.45, 0.3, 1.0]
_DRAWER_WOOD = [0.72, 0.55, 0.38, 1.0]
_METAL = [0.35, 0.35, 0.38, 1.0]


def latch_force(opening: float) -> float:
    """Magnitude [N] of the latch force toward closed at drawer opening `opening` [m]."""
    if opening >= LATCH_RANGE:
        return 0.0
    return LATCH_FORCE * (1.0 - max(opening, 0.0) / LATCH_RANGE)


@dataclass(frozen=True)
class OpenDrawerParams:
    """One episode's cabinet pose offsets: dx, dy [m] in the world (dx > 0: farther from
    the robot) and yaw [rad] about the vertical through the drawer front centre."""

    dx: float
    dy: float
    yaw: float

    @property
    def front_xy(self) -> tuple[float, float]:
        """World x, y [m] of the cabinet frame origin (drawer front centre, on the floor)."""
        return NOMINAL_FRONT_X + self.dx, NOMINAL_Y + self.dy


def _box(body: mujoco.MjsBody, name: str, lo, hi, rgba, mass: float | None = None) -> mujoco.MjsGeom:
    """A box geom spanning the corners `lo`..`hi` [m] in `body`'s frame."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.pos = (lo + hi) / 2
    g.size = (hi - lo) / 2
    g.rgba = rgba
    if mass is not None:
        g.mass = mass
    return g


class OpenDrawer(Task):
    """Crouch, insert the right hand into the handle slot, break the latch, pull >= 0.20 m."""

    name = "open_drawer"
    time_limit = 30.0

    # -- parameters ----------------------------------------------------------------------
    def sample_params(self, rng: np.random.Generator, variation: str) -> OpenDrawerParams:
        if variation not in VARIATIONS:
            raise UnknownNameError(f"unknown variation {variation!r}; valid: {', '.join(VARIATIONS)}")
        ranges = SEEN_OFFSETS if variation == "seen" else UNSEEN_OFFSETS
        values = {}
        for key in ("dx", "dy", "yaw"):
            lo, hi = ranges[key]
            # Magnitude in [lo, hi] with a random sign: for seen (lo = 0) this is uniform on
            # [-hi, hi]; for unseen it is uniform on the two bands outside the seen box.
            values[key] = float(rng.choice((-1.0, 1.0)) * rng.uniform(lo, hi))
        return OpenDrawerParams(**values)

    # -- scene ---------------------------------------------------------------------------
    def build(self, spec: mujoco.MjSpec) -> None:
        p = self.params
        depth, width, height = CABINET_SIZE
        half_w = width / 2
        cab = spec.worldbody.add_body()
        cab.name = "cabinet"
        cab.pos = [*p.front_xy, 0.0]
        cab.quat = [np.cos(p.yaw / 2), 0.0, 0.0, np.sin(p.yaw / 2)]
        _box(cab, "cabinet_base", [0, -half_w, 0], [depth, half_w, _CAVITY_BOTTOM], _WOOD)
        _box(cab, "cabinet_side_left", [0, half_w - _PANEL, _CAVITY_BOTTOM], [depth, half_w, _CAVITY_TOP], _WOOD)
        _box(cab, "cabinet_side_right", [0, -half_w, _CAVITY_BOTTOM], [depth, -half_w + _PANEL, _CAVITY_TOP], _WOOD)
        _box(
            cab,
            "cabinet_back",
            [depth - _PANEL, -half_w + _PANEL, _CAVITY_BOTTOM],
            [depth, half_w - _PANEL, _CAVITY_TOP],
            _WOOD,
        )
        _box(cab, "cabinet_top", [0, -half_w, _CAVITY_TOP], [depth, half_w, height], _WOOD)

        drawer = cab.add_body()
        drawer.name = "drawer"
        slide = drawer.add_joint()
        slide.name = "drawer_slide"
        slide.type = mujoco.mjtJoint.mjJNT_SLIDE
        slide.axis = [-1.0, 0.0, 0.0]  # toward the robot: positive position = open
        slide.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        slide.range = [0.0, DRAWER_TRAVEL]
        slide.damping = [DRAWER_DAMPING, 0.0, 0.0]
        slide.frictionloss = DRAWER_FRICTIONLOSS
        z0, z1 = _DRAWER_Z
        hw, t, dd = _DRAWER_HALF_WIDTH, _FRONT_THICKNESS, _DRAWER_DEPTH
        box_top = HANDLE_HEIGHT + 0.04  # drawer box sides are lower than the front panel
        _box(drawer, "drawer_front", [0, -hw, z0], [t, hw, z1], _DRAWER_WOOD, _PART_MASS["front"])
        _box(
            drawer,
            "drawer_bottom",
            [t, -hw + 0.008, z0],
            [dd, hw - 0.008, z0 + 0.012],
            _DRAWER_WOOD,
            _PART_MASS["bottom"],
        )
        _box(
            drawer,
            "drawer_side_left",
            [t, hw - 0.018, z0 + 0.012],
            [dd, hw - 0.008, box_top],
            _DRAWER_WOOD,
            _PART_MASS["side"],
        )
        _box(
            drawer,
            "drawer_side_right",
            [t, -hw + 0.008, z0 + 0.012],
            [dd, -hw + 0.018, box_top],
            _DRAWER_WOOD,
            _PART_MASS["side"],
        )
        _box(
            drawer,
            "drawer_back",
            [dd - 0.01, -hw + 0.018, z0 + 0.012],
            [dd, hw - 0.018, box_top],
            _DRAWER_WOOD,
            _PART_MASS["back"],
        )
        # Handle: bar and standoffs on the robot's side of the front (-x of the cabinet frame).
        bz0, bz1 = HANDLE_HEIGHT - HANDLE_BAR_HEIGHT / 2, HANDLE_HEIGHT + HANDLE_BAR_HEIGHT / 2
        sw = SLOT_WIDTH / 2
        _box(
            drawer,
            "drawer_handle_bar",
            [-SLOT_DEPTH - _BAR_DEPTH, -sw - _STANDOFF_WIDTH, bz0],
            [-SLOT_DEPTH, sw + _STANDOFF_WIDTH, bz1],
            _METAL,
            _PART_MASS["bar"],
        )
        _box(
            drawer,
            "drawer_handle_standoff_left",
            [-SLOT_DEPTH, sw, bz0],
            [0, sw + _STANDOFF_WIDTH, bz1],
            _METAL,
            _PART_MASS["standoff"],
        )
        _box(
            drawer,
            "drawer_handle_standoff_right",
            [-SLOT_DEPTH, -sw - _STANDOFF_WIDTH, bz0],
            [0, -sw, bz1],
            _METAL,
            _PART_MASS["standoff"],
        )
        slot = drawer.add_site()
        slot.name = "drawer_handle_slot"
        slot.type = mujoco.mjtGeom.mjGEOM_BOX
        lo = np.array([-SLOT_DEPTH, -sw, bz0])
        hi = np.array([0.0, sw, bz1 + SLOT_ENTRY_MARGIN])
        slot.pos = (lo + hi) / 2
        slot.size = (hi - lo) / 2
        slot.rgba = [0.2, 0.8, 0.2, 0.15]
        slot.group = 4  # hidden by default; shows the hand_inserted volume when enabled

        # The slide joint guides the drawer; carcass contacts would only add spurious friction.
        excl = spec.add_exclude()
        excl.bodyname1 = "cabinet"
        excl.bodyname2 = "drawer"

    def bind(self, model: mujoco.MjModel) -> None:
        self._joint = model.joint("drawer_slide").id
        self._qadr = int(model.jnt_qposadr[self._joint])
        self._dof = int(model.jnt_dofadr[self._joint])
        self._drawer = model.body("drawer").id
        self._slot = model.site("drawer_handle_slot").id
        self._slot_half = model.site_size[self._slot].copy()
        self._hand = model.geom(_HAND_GEOM).id
        self._hand_half_length = float(model.geom_size[self._hand][1])
        task_bodies = {model.body("cabinet").id, self._drawer}
        robot_root = model.body_rootid[model.body("pelvis").id]
        self._task_geom = np.isin(model.geom_bodyid, list(task_bodies))
        self._robot_geom = model.body_rootid[model.geom_bodyid] == robot_root

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        data.qpos[self._qadr] = 0.0
        data.qvel[self._dof] = 0.0
        data.qfrc_applied[self._dof] = 0.0
        self._hand_inserted = False
        self._pulled = False
        self._max_contact_force = 0.0
        self._max_speed = 0.0

    def before_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        # Assigned, not added: qfrc_applied persists across steps and the latch depends on q.
        data.qfrc_applied[self._dof] = -latch_force(float(data.qpos[self._qadr]))

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> None:
        self._hand_inserted = self._hand_inserted or self._hand_in_slot(data)
        self._pulled = self._pulled or self._opening(data) > PULLED_OPENING
        self._max_contact_force = max(self._max_contact_force, self._contact_force(ctx.contacts))
        self._max_speed = max(self._max_speed, abs(float(data.qvel[self._dof])))

    # -- ground truth --------------------------------------------------------------------
    def _opening(self, data: mujoco.MjData) -> float:
        return float(data.qpos[self._qadr])

    def _hand_in_slot(self, data: mujoco.MjData) -> bool:
        """Whether the hand capsule's axis segment meets the slot box site (world poses from
        kinematics). In the box's frame the segment is p(t) = c + t a, |t| <= h; it meets
        the box |x_i| <= s_i where the slabs' t intervals [(-s_i - c_i) / a_i,
        (s_i - c_i) / a_i] (all t when a_i = 0 and |c_i| <= s_i) intersect within [-h, h]."""
        rot = data.site_xmat[self._slot].reshape(3, 3)
        c = rot.T @ (data.geom_xpos[self._hand] - data.site_xpos[self._slot])
        a = rot.T @ data.geom_xmat[self._hand].reshape(3, 3)[:, 2]
        lo, hi = -self._hand_half_length, self._hand_half_length
        for i in range(3):
            half = self._slot_half[i]
            if abs(a[i]) < 1e-12:
                if abs(c[i]) > half:
                    return False
                continue
            t0, t1 = (-half - c[i]) / a[i], (half - c[i]) / a[i]
            lo, hi = max(lo, min(t0, t1)), min(hi, max(t0, t1))
            if lo > hi:
                return False
        return True

    def _contact_force(self, contacts: ContactTable) -> float:
        """Sum of normal forces [N] of robot-cabinet/drawer contacts in the current state."""
        return contacts.normal_sum(self._robot_geom, self._task_geom)

    def status(self, model: mujoco.MjModel, data: mujoco.MjData, ctx: TaskContext) -> TaskStatus:
        opening = self._opening(data)
        contact = self._contact_force(ctx.contacts)
        max_contact = max(self._max_contact_force, contact)
        max_speed = max(self._max_speed, abs(float(data.qvel[self._dof])))
        stages = {
            "hand_inserted": self._hand_inserted or self._hand_in_slot(data),
            "pulled": self._pulled or opening > PULLED_OPENING,
        }
        failure = None
        if max_contact > CONTACT_FORCE_LIMIT:
            failure = (
                f"excessive_contact_force: robot-cabinet contact force {max_contact:.0f} N "
                f"> {CONTACT_FORCE_LIMIT:.0f} N"
            )
        elif max_speed > DRAWER_SPEED_LIMIT:
            failure = f"drawer_yanked: drawer speed {max_speed:.2f} m/s > {DRAWER_SPEED_LIMIT:.1f} m/s"
        metrics = {
            "opening": opening,
            "latch_force": latch_force(opening),
            "contact_force": contact,
            "max_contact_force": max_contact,
            "max_drawer_speed": max_speed,
        }
        return TaskStatus(success=opening >= SUCCESS_OPENING, failure=failure, stages=stages, metrics=metrics)

    # -- initial posture -----------------------------------------------------------------
    def initial_whole_body(self) -> WholeBodyCommand:
        # The handle is at 0.52 m: crouch to 0.55 m and lean the torso forward.
        return WholeBodyCommand(base_height=0.55, waist_pitch=0.45)

    def initial_arm_posture(self) -> dict[str, float]:
        return dict(_PRE_REACH)


#: Right-arm pre-reach [rad]: in the crouch, palm at world ~(0.22, -0.13, 0.64) m, about
#: 0.17 m short of and 0.11 m above the nominal slot, hand pointing forward (horizontal), all
#: joints well inside their ranges (found once with a damped least-squares IK). Its lowest
#: point stays > 3 cm above the bar top at every offset even after the arm sags under the
#: hold gains, so the hand never rests on the handle at reset; it must still lift over the
#: bar, turn fingers-down and drop into the slot.
_PRE_REACH = MappingProxyType(
    {
        "right_shoulder_pitch_joint": 0.42,
        "right_shoulder_roll_joint": -0.22,
        "right_shoulder_yaw_joint": 0.31,
        "right_elbow_joint": -0.6,
        "right_wrist_roll_joint": -0.14,
        "right_wrist_pitch_joint": -0.26,
        "right_wrist_yaw_joint": -0.31,
    }
)
