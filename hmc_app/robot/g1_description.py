"""The G1 29-DoF (rev 1.0) robot description, built in code with `mujoco.MjSpec`.

Kinematics (link offsets, joint axes and ranges), link inertias and the capsule collision
set are the numbers of Unitree's public G1 29-DoF rev 1.0 model (its MJCF in
unitree_ros/unitree_mujoco, `g1_29dof_rev_1_0.xml`), entered here as
a table of the left side and the centre line; the right side is its mirror image in the
sagittal (x-z) plane. Mirroring maps a position (x, y, z) to (x, -y, z), a frame rotation
quaternion (w, x, y, z) to (w, -x, y, -z), an inertia tensor I to M I M with
M = diag(1, -1, 1), and a joint range about a roll or yaw axis [lo, hi] to [-hi, -lo]
(pitch ranges are unchanged).

Visual geometry is primitive shapes only (no meshes): the collision capsules are drawn in
the robot's colours, plus a few visual-only shapes for the torso, head and feet.

Every joint gets a `general` actuator whose force is the Unitree SDK2 low-level law
``tau = kp (q_d - q) + kd (dq_d - dq) + tau_ff``: ctrl carries ``kp q_d + kd dq_d + tau_ff``
and the bias terms ``-kp q - kd dq`` (set per command by the simulator), with the force
clamped to the motor's torque limit. Expressing the PD part as actuator bias lets MuJoCo's
implicit integrator treat kd implicitly, which keeps a 2 ms step stable on the light wrists.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TypeVar, cast

import mujoco
import numpy as np

from hmc_app.geometry import quaternion_wxyz_to_matrix
from hmc_app.robot.g1_constants import (
    ALL_JOINTS,
    HEAD_CAMERA,
    HOME_PELVIS_HEIGHT,
    HOME_QPOS,
    IMU_IN_PELVIS,
    JOINT_MOTOR,
)

__all__ = [
    "build_g1_spec",
    "equip_g1_spec",
    "HAND_SKIN_SOLIMP",
    "HAND_SKIN_PRIORITY",
    "TASK_SURFACE_PRIORITY",
    "G1_MODEL_NAME",
    "HEAD_CAMERA_FOVY_DEG",
    "HEAD_CAMERA_RESOLUTION",
]

G1_MODEL_NAME = "hmc_g1_29dof_rev_1_0"
#: Intel RealSense D435i colour stream: 848 x 480 at about 87 deg x 58 deg.
HEAD_CAMERA_FOVY_DEG = 58.0
HEAD_CAMERA_RESOLUTION = (848, 480)
#: Head camera pitched down toward the workspace in front of the robot, [rad].
HEAD_CAMERA_PITCH = 0.75

#: The hands' skin (MuJoCo solimp: impedance d0 at zero penetration, d_width at `width` [m]
#: and beyond): a contact on a hand is soft where it begins and stiffens over 4 mm, as the
#: rubber pads of a real hand do, instead of MuJoCo's default (0.9 to 0.95 over 1 mm), under
#: which a hand brushing a handle with 5-8 N made and broke contact from one 2 ms step to the
#: next (the force jumping between 0 and 8 N). The hand capsules' MuJoCo `priority` is
#: `HAND_SKIN_PRIORITY`, so the skin (with the hand's friction and contact dimension) governs a
#: hand's contacts with every geom of a lower priority: the drawer, the cabinet, the robot's
#: own capsules. A task geom whose own friction must win (the wipe's table, the bottle) sits
#: above it, at `TASK_SURFACE_PRIORITY`, and its contacts keep MuJoCo's default impedance.
HAND_SKIN_SOLIMP = (0.01, 0.95, 0.004, 0.5, 2.0)
HAND_SKIN_PRIORITY = 1
TASK_SURFACE_PRIORITY = 2

_Vec = TypeVar("_Vec", bound=tuple[float, ...])

_DARK = (0.2, 0.2, 0.22, 1.0)
_SILVER = (0.72, 0.72, 0.75, 1.0)
_ACCENT = (0.15, 0.35, 0.75, 1.0)


@dataclass(frozen=True)
class _Capsule:
    name: str
    radius: float
    fromto: tuple[float, float, float, float, float, float]
    rgba: tuple[float, float, float, float] = _SILVER


@dataclass(frozen=True)
class _Link:
    """One body: placement in its parent [m], its hinge joint (every link has one), and its inertia."""

    name: str
    parent: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] | None
    joint: str
    axis: tuple[float, float, float]
    range: tuple[float, float]
    mass: float
    com: tuple[float, float, float]
    inertia_quat: tuple[float, float, float, float]
    principal_inertia: tuple[float, float, float]
    capsules: tuple[_Capsule, ...] = field(default_factory=tuple)
    spheres: tuple[tuple[str, float, tuple[float, float, float]], ...] = field(default_factory=tuple)


def _foot_capsules(side: str) -> tuple[_Capsule, ...]:
    # Seven thin capsules along the sole, 0.025 m below the ankle-roll frame.
    rows = (
        (0.1, -0.026, 0.05, -0.027),
        (-0.044, -0.018, 0.123, -0.018),
        (-0.052, -0.01, 0.13, -0.01),
        (-0.054, 0.0, 0.132, 0.0),
        (-0.052, 0.01, 0.13, 0.01),
        (-0.044, 0.018, 0.123, 0.018),
        (0.1, 0.026, 0.05, 0.026),
    )
    return tuple(
        _Capsule(f"{side}_foot{i + 1}_collision", 0.01, (x0, y0, -0.025, x1, y1, -0.025), _DARK)
        for i, (x0, y0, x1, y1) in enumerate(rows)
    )


# Centre line and left side; the right side is mirrored from the left by `_mirror`.
_LINKS_LEFT_AND_CENTRE: tuple[_Link, ...] = (
    _Link(
        "left_hip_pitch_link",
        "pelvis",
        (0, 0.064452, -0.1027),
        None,
        "left_hip_pitch_joint",
        (0, 1, 0),
        (-2.5307, 2.8798),
        1.35,
        (0.002741, 0.047791, -0.02606),
        (0.954862, 0.293964, 0.0302556, 0.030122),
        (0.00181517, 0.00153422, 0.00116212),
    ),
    _Link(
        "left_hip_roll_link",
        "left_hip_pitch_link",
        (0, 0.052, -0.030465),
        (0.996179, 0, -0.0873386, 0),
        "left_hip_roll_joint",
        (1, 0, 0),
        (-0.5236, 2.9671),
        1.52,
        (0.029812, -0.001045, -0.087934),
        (0.977808, -1.97119e-05, 0.205576, -0.0403793),
        (0.00254986, 0.00241169, 0.00148755),
        capsules=(_Capsule("left_hip_collision", 0.06, (0.02, 0, 0, 0.02, 0, -0.08), _DARK),),
    ),
    _Link(
        "left_hip_yaw_link",
        "left_hip_roll_link",
        (0.025001, 0, -0.12412),
        None,
        "left_hip_yaw_joint",
        (0, 0, 1),
        (-2.7576, 2.7576),
        1.702,
        (-0.057709, -0.010981, -0.15078),
        (0.600598, 0.15832, 0.223482, 0.751181),
        (0.00776166, 0.00717575, 0.00160139),
        capsules=(_Capsule("left_thigh_collision", 0.055, (0, 0, -0.03, -0.06, 0, -0.17)),),
    ),
    _Link(
        "left_knee_link",
        "left_hip_yaw_link",
        (-0.078273, 0.0021489, -0.17734),
        (0.996179, 0, 0.0873386, 0),
        "left_knee_joint",
        (0, 1, 0),
        (-0.087267, 2.8798),
        1.932,
        (0.005457, 0.003964, -0.12074),
        (0.923418, -0.0327699, 0.0158246, 0.382067),
        (0.0113804, 0.0112778, 0.00146458),
        capsules=(
            _Capsule("left_shin_collision", 0.045, (0.01, 0, 0, 0.01, 0, -0.15)),
            _Capsule("left_linkage_brace_collision", 0.03, (0.01, 0, -0.2, 0.01, 0, -0.28), _DARK),
        ),
    ),
    _Link(
        "left_ankle_pitch_link",
        "left_knee_link",
        (0, -9.4445e-05, -0.30001),
        None,
        "left_ankle_pitch_joint",
        (0, 1, 0),
        (-0.87267, 0.5236),
        0.074,
        (-0.007269, 0, 0.011137),
        (0.603053, 0.369225, 0.369225, 0.603053),
        (1.89e-05, 1.40805e-05, 6.9195e-06),
    ),
    _Link(
        "left_ankle_roll_link",
        "left_ankle_pitch_link",
        (0, 0, -0.017558),
        None,
        "left_ankle_roll_joint",
        (1, 0, 0),
        (-0.2618, 0.2618),
        0.608,
        (0.026505, 0, -0.016425),
        (-0.000481092, 0.728482, -0.000618967, 0.685065),
        (0.00167218, 0.0016161, 0.000217621),
        capsules=_foot_capsules("left"),
    ),
    _Link(
        "waist_yaw_link",
        "pelvis",
        (0, 0, 0),
        None,
        "waist_yaw_joint",
        (0, 0, 1),
        (-2.618, 2.618),
        0.214,
        (0.003494, 0.000233, 0.018034),
        (0.289697, 0.591001, -0.337795, 0.672821),
        (0.000163531, 0.000107714, 0.000102205),
    ),
    _Link(
        "waist_roll_link",
        "waist_yaw_link",
        (-0.0039635, 0, 0.044),
        None,
        "waist_roll_joint",
        (1, 0, 0),
        (-0.52, 0.52),
        0.086,
        (0, 2.3e-05, 0),
        (0.5, 0.5, -0.5, 0.5),
        (8.245e-06, 7.079e-06, 6.339e-06),
    ),
    _Link(
        "torso_link",
        "waist_roll_link",
        (0, 0, 0),
        None,
        "waist_pitch_joint",
        (0, 1, 0),
        (-0.52, 0.52),
        7.818,
        (0.00203158, 0.000339683, 0.184568),
        (0.999803, -6.03319e-05, 0.0198256, 0.00131986),
        (0.121847, 0.109825, 0.0273735),
        capsules=(_Capsule("torso_collision", 0.09, (0.01, 0, 0.08, 0.01, 0, 0.2), _SILVER),),
        spheres=(("head_collision", 0.06, (0, 0, 0.43)),),
    ),
    _Link(
        "left_shoulder_pitch_link",
        "torso_link",
        (0.0039563, 0.10022, 0.24778),
        (0.990264, 0.139201, 1.38722e-05, -9.86868e-05),
        "left_shoulder_pitch_joint",
        (0, 1, 0),
        (-3.0892, 2.6704),
        0.718,
        (0, 0.035892, -0.011628),
        (0.654152, 0.0130458, -0.326267, 0.68225),
        (0.000465864, 0.000432842, 0.000406394),
    ),
    _Link(
        "left_shoulder_roll_link",
        "left_shoulder_pitch_link",
        (0, 0.038, -0.013831),
        (0.990268, -0.139172, 0, 0),
        "left_shoulder_roll_joint",
        (1, 0, 0),
        (-1.5882, 2.2515),
        0.643,
        (-0.000227, 0.00727, -0.063243),
        (0.701256, -0.0196223, -0.00710317, 0.712604),
        (0.000691311, 0.000618011, 0.000388977),
    ),
    _Link(
        "left_shoulder_yaw_link",
        "left_shoulder_roll_link",
        (0, 0.00624, -0.1032),
        None,
        "left_shoulder_yaw_joint",
        (0, 0, 1),
        (-2.618, 2.618),
        0.734,
        (0.010773, -0.002949, -0.072009),
        (0.716879, -0.0964829, -0.0679942, 0.687134),
        (0.00106187, 0.00103217, 0.000400661),
        capsules=(_Capsule("left_shoulder_yaw_collision", 0.035, (0, 0, -0.08, 0, 0, 0.05)),),
    ),
    _Link(
        "left_elbow_link",
        "left_shoulder_yaw_link",
        (0.015783, 0, -0.080518),
        None,
        "left_elbow_joint",
        (0, 1, 0),
        (-1.0472, 2.0944),
        0.6,
        (0.064956, 0.004454, -0.010062),
        (0.541765, 0.636132, 0.388821, 0.388129),
        (0.000443035, 0.000421612, 0.000259353),
        capsules=(_Capsule("left_elbow_yaw_collision", 0.035, (-0.01, 0, -0.01, 0.08, 0, -0.01)),),
    ),
    _Link(
        "left_wrist_roll_link",
        "left_elbow_link",
        (0.1, 0.00188791, -0.01),
        None,
        "left_wrist_roll_joint",
        (1, 0, 0),
        (-1.97222, 1.97222),
        0.085445,
        (0.0171394, 0.000537591, 4.8864e-07),
        (0.575338, 0.411667, -0.574906, 0.411094),
        (5.48211e-05, 4.96646e-05, 3.57798e-05),
    ),
    _Link(
        "left_wrist_pitch_link",
        "left_wrist_roll_link",
        (0.038, 0, 0),
        None,
        "left_wrist_pitch_joint",
        (0, 1, 0),
        (-1.61443, 1.61443),
        0.48405,
        (0.0229999, -0.00111685, -0.00111658),
        (0.249998, 0.661363, 0.293036, 0.643608),
        (0.000430353, 0.000429873, 0.000164648),
        capsules=(_Capsule("left_wrist_collision", 0.035, (-0.01, 0, 0, 0.06, 0, 0), _DARK),),
    ),
    _Link(
        "left_wrist_yaw_link",
        "left_wrist_pitch_link",
        (0.046, 0, 0),
        None,
        "left_wrist_yaw_joint",
        (0, 0, 1),
        (-1.61443, 1.61443),
        0.254576,
        (0.0708244, 0.000191745, 0.00161742),
        (0.510571, 0.526295, 0.468078, 0.493188),
        (0.000646113, 0.000559993, 0.000147566),
        capsules=(_Capsule("left_hand_collision", 0.035, (0.07, 0, 0, 0.15, -0.02, 0), _DARK),),
    ),
)


@dataclass(frozen=True)
class _Inertial:
    """A body's mass [kg], COM in the body frame [m] and inertia (principal axes, moments [kg m^2])."""

    mass: float
    com: tuple[float, float, float]
    inertia_quat: tuple[float, float, float, float]
    principal_inertia: tuple[float, float, float]


_PELVIS = _Inertial(
    mass=3.813,
    com=(0, 0, -0.07605),
    inertia_quat=(1, 0, -0.000399148, 0),
    principal_inertia=(0.010549, 0.0093089, 0.0079184),
)

#: Palm site 0.08 m along x of the wrist-yaw link.
_PALM_OFFSET = (0.08, 0.0, 0.0)
_HEAD_CENTRE_IN_TORSO = (0.0, 0.0, 0.43)

#: Body pairs whose capsules overlap by construction at the joints.
_CONTACT_EXCLUDES = (
    ("left_elbow_link", "left_wrist_pitch_link"),
    ("right_elbow_link", "right_wrist_pitch_link"),
    ("pelvis", "left_hip_roll_link"),
    ("pelvis", "right_hip_roll_link"),
    ("pelvis", "left_hip_yaw_link"),
    ("pelvis", "right_hip_yaw_link"),
    ("torso_link", "left_shoulder_yaw_link"),
    ("torso_link", "right_shoulder_yaw_link"),
    ("left_hip_yaw_link", "left_knee_link"),
    ("right_hip_yaw_link", "right_knee_link"),
)


def _full_inertia(quat, principal) -> np.ndarray:
    r = quaternion_wxyz_to_matrix(quat)
    return r @ np.diag(principal) @ r.T


_M = np.diag([1.0, -1.0, 1.0])


def _mirror_name(name: str) -> str:
    return name.replace("left_", "right_") if name.startswith("left_") else name


def _mirror_vec(v: _Vec) -> _Vec:
    """v (one or more 3-vectors, concatenated) mirrored through the sagittal plane: y negated."""
    out = list(v)
    for i in range(0, len(out), 3):
        out[i + 1] = -out[i + 1]
    return cast(_Vec, tuple(out))  # same length as v


def _mirror_quat(q):
    if q is None:
        return None
    w, x, y, z = q
    return (w, -x, y, -z)


def _mirror_range(axis, rng):
    if axis[1] != 0:  # pitch: angle unchanged by the mirror
        return rng
    return (-rng[1], -rng[0])


def _mirror(link: _Link) -> _Link:
    return _Link(
        name=_mirror_name(link.name),
        parent=_mirror_name(link.parent),
        pos=_mirror_vec(link.pos),
        quat=_mirror_quat(link.quat),
        joint=_mirror_name(link.joint),
        axis=link.axis,
        range=_mirror_range(link.axis, link.range),
        mass=link.mass,
        com=_mirror_vec(link.com),
        inertia_quat=link.inertia_quat,  # replaced by the mirrored full inertia below
        principal_inertia=link.principal_inertia,
        capsules=tuple(_Capsule(_mirror_name(c.name), c.radius, _mirror_vec(c.fromto), c.rgba) for c in link.capsules),
        spheres=tuple((_mirror_name(n), r, _mirror_vec(p)) for n, r, p in link.spheres),
    )


def _all_links() -> list[tuple[_Link, np.ndarray]]:
    """Every link with its full inertia tensor about the COM, in kinematic-tree order."""
    out: list[tuple[_Link, np.ndarray]] = []
    for link in _LINKS_LEFT_AND_CENTRE:
        inertia = _full_inertia(link.inertia_quat, link.principal_inertia)
        out.append((link, inertia))
        if link.name.startswith("left_"):
            out.append((_mirror(link), _M @ inertia @ _M))
    return out


def _set_inertia(body: mujoco.MjsBody, mass: float, com, inertia: np.ndarray) -> None:
    body.explicitinertial = True
    body.mass = mass
    body.ipos = com
    body.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]


def _add_capsule(body: mujoco.MjsBody, cap: _Capsule) -> None:
    g = body.add_geom()
    g.name = cap.name
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.size = [cap.radius, 0, 0]
    g.fromto = cap.fromto
    g.rgba = cap.rgba
    g.group = 0
    g.friction = [1.0, 0.02, 0.002]
    if cap.name.endswith("_hand_collision"):
        g.solimp = list(HAND_SKIN_SOLIMP)
        g.priority = HAND_SKIN_PRIORITY


def _add_visual_box(body: mujoco.MjsBody, name: str, pos, half, rgba) -> None:
    g = body.add_geom()
    g.name = name
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = half
    g.pos = pos
    g.rgba = rgba
    g.contype = 0
    g.conaffinity = 0
    g.group = 1
    g.density = 0.0


def _tree_joint_order() -> list[str]:
    """Hinge joints in MuJoCo's compiled order: depth-first over the tree, children in
    the order they were added."""
    links = [link for link, _ in _all_links()]
    children: dict[str, list[_Link]] = {}
    for link in links:
        children.setdefault(link.parent, []).append(link)
    order: list[str] = []

    def visit(name: str) -> None:
        for child in children.get(name, []):
            order.append(child.joint)
            visit(child.name)

    visit("pelvis")
    return order


def build_g1_spec() -> mujoco.MjSpec:
    """Build the G1 as an `MjSpec`: floating pelvis, 29 hinge joints with motor armature,
    SDK2-law actuators, palm and IMU sites, IMU sensors, a D435i-like head camera and the
    `home` keyframe (pelvis at 0.7837 m). No meshes and no files are read."""
    spec = mujoco.MjSpec()
    spec.modelname = G1_MODEL_NAME
    spec.compiler.degree = False
    spec.compiler.autolimits = True

    pelvis = spec.worldbody.add_body()
    pelvis.name = "pelvis"
    pelvis.pos = [0, 0, HOME_PELVIS_HEIGHT]
    _set_inertia(pelvis, _PELVIS.mass, _PELVIS.com, _full_inertia(_PELVIS.inertia_quat, _PELVIS.principal_inertia))
    fj = pelvis.add_freejoint()
    fj.name = "floating_base_joint"
    g = pelvis.add_geom()
    g.name = "pelvis_collision"
    g.type = mujoco.mjtGeom.mjGEOM_SPHERE
    g.size = [0.07, 0, 0]
    g.pos = [0, 0, -0.08]
    g.rgba = _DARK
    _add_visual_box(pelvis, "pelvis_visual", [0, 0, -0.06], [0.05, 0.11, 0.05], _DARK)
    imu = pelvis.add_site()
    imu.name = "imu_in_pelvis"
    imu.pos = IMU_IN_PELVIS
    imu.size = [0.01, 0, 0]

    bodies = {"pelvis": pelvis}
    for link, inertia in _all_links():
        body = bodies[link.parent].add_body()
        body.name = link.name
        body.pos = link.pos
        if link.quat is not None:
            body.quat = link.quat
        _set_inertia(body, link.mass, link.com, inertia)
        j = body.add_joint()
        j.name = link.joint
        j.type = mujoco.mjtJoint.mjJNT_HINGE
        j.axis = link.axis
        j.range = link.range
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.armature = JOINT_MOTOR[link.joint].reflected_inertia
        for cap in link.capsules:
            _add_capsule(body, cap)
        for name, radius, pos in link.spheres:
            s = body.add_geom()
            s.name = name
            s.type = mujoco.mjtGeom.mjGEOM_SPHERE
            s.size = [radius, 0, 0]
            s.pos = pos
            s.rgba = _SILVER
        bodies[link.name] = body

    torso = bodies["torso_link"]
    _add_visual_box(torso, "torso_visual", [0.0, 0, 0.16], [0.07, 0.1, 0.11], _SILVER)
    _add_visual_box(torso, "chest_plate_visual", [0.072, 0, 0.17], [0.004, 0.07, 0.06], _ACCENT)
    imu_t = torso.add_site()
    imu_t.name = "imu_in_torso"
    imu_t.pos = [-0.03959, -0.00224, 0.14792]
    imu_t.size = [0.01, 0, 0]
    for side in ("left", "right"):
        foot = bodies[f"{side}_ankle_roll_link"]
        _add_visual_box(foot, f"{side}_foot_visual", [0.04, 0, -0.02], [0.09, 0.03, 0.012], _DARK)

    for b1, b2 in _CONTACT_EXCLUDES:
        ex = spec.add_exclude()
        ex.bodyname1 = b1
        ex.bodyname2 = b2

    equip_g1_spec(spec)
    key = spec.add_key()
    key.name = "home"
    qpos = [0.0, 0.0, HOME_PELVIS_HEIGHT, 1.0, 0.0, 0.0, 0.0]
    qpos += [HOME_QPOS.get(j, 0.0) for j in _tree_joint_order()]
    key.qpos = qpos
    return spec


def _body_of_joint(spec: mujoco.MjSpec, joint: str) -> mujoco.MjsBody:
    return spec.joint(joint).parent


def equip_g1_spec(spec: mujoco.MjSpec) -> None:
    """Add what hmc_app needs on any G1 description with the standard joint names: one
    SDK2-law actuator per joint (in `ALL_JOINTS` order), IMU sensors on the pelvis, palm
    sites and the head camera (each only where the description lacks it)."""
    pelvis = spec.body("pelvis")
    if spec.site("imu_in_pelvis") is None:
        imu = pelvis.add_site()
        imu.name = "imu_in_pelvis"
        imu.pos = IMU_IN_PELVIS
        imu.size = [0.01, 0, 0]
    for side in ("left", "right"):
        if spec.site(f"{side}_palm") is None:
            palm = _body_of_joint(spec, f"{side}_wrist_yaw_joint").add_site()
            palm.name = f"{side}_palm"
            palm.pos = _PALM_OFFSET
            palm.size = [0.01, 0, 0]
    if spec.camera(HEAD_CAMERA) is None:
        cam = _body_of_joint(spec, "waist_pitch_joint").add_camera()
        cam.name = HEAD_CAMERA
        cam.pos = [0.06, 0.0, _HEAD_CENTRE_IN_TORSO[2]]
        s, c = np.sin(HEAD_CAMERA_PITCH), np.cos(HEAD_CAMERA_PITCH)
        # The camera looks along its -z: forward (+x of the torso) pitched down; image right is -y.
        cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
        cam.alt.xyaxes = [0, -1, 0, s, 0, c]
        cam.fovy = HEAD_CAMERA_FOVY_DEG
        cam.resolution = list(HEAD_CAMERA_RESOLUTION)

    for joint in ALL_JOINTS:
        act = spec.add_actuator()
        act.name = joint
        act.target = joint
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm[0] = 1.0
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        lim = JOINT_MOTOR[joint].torque_limit
        act.forcerange = [-lim, lim]

    for kind, name in (
        (mujoco.mjtSensor.mjSENS_FRAMEQUAT, "imu_quat"),
        (mujoco.mjtSensor.mjSENS_GYRO, "imu_gyro"),
        (mujoco.mjtSensor.mjSENS_ACCELEROMETER, "imu_acc"),
    ):
        sensor = spec.add_sensor()
        sensor.name = name
        sensor.type = kind
        sensor.objtype = mujoco.mjtObj.mjOBJ_SITE
        sensor.objname = "imu_in_pelvis"
