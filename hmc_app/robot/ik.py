"""Differential inverse kinematics for the G1's arms and waist (mink).

`ArmWaistIK` turns two palm pose targets (pelvis frame) and a waist posture into joint
targets q_d for the 17 upper-body joints (`UPPER_BODY_JOINTS` order), which the
joint-space experts track. Each `solve` runs a few iterations of mink's QP:

    min_v  sum_h || e_palm_h + J_h v dt ||^2_W  +  || e_posture + v dt ||^2_Wp
    s.t.   q_min <= q + v dt <= q_max                   (ConfigurationLimit)
           d_ij(q + v dt) >= d_min for hand/torso pairs (CollisionAvoidanceLimit)
           and hand/obstacle pairs (e.g. the table top)
           |v| <= v_max (2 rad/s arms, 1 rad/s waist)  (VelocityLimit)

The IK runs on its own MuJoCo model of the robot alone: the floating base and the legs
are removed, so the pelvis is the model's world frame and every pose is a pelvis-frame
pose, exactly what the Cartesian experts take. Obstacles (task furniture) are boxes on
mocap bodies whose pelvis-frame poses the caller updates (`set_obstacle_pose`). The IK keeps
its own configuration and integrates it, so the q_d it returns is smooth; `reset(q)`
snaps it to a measured posture (bumpless start, snap gizmos to hands).

Units: positions [m], angles [rad], dt [s].
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from hmc_app.errors import ConfigError
from hmc_app.robot.g1_constants import LEG_JOINTS, PALM_SITES, UPPER_BODY_JOINTS

__all__ = ["ArmWaistIK", "IKObstacle", "HAND_GEOMS", "TORSO_GEOMS", "robot_only_spec"]

#: Robot collision geoms that the hands must keep out of (and the geoms that count as hands).
HAND_GEOMS: tuple[tuple[str, ...], tuple[str, ...]] = (
    ("left_hand_collision", "left_wrist_collision"),
    ("right_hand_collision", "right_wrist_collision"),
)
TORSO_GEOMS: tuple[str, ...] = ("torso_collision", "pelvis_collision", "head_collision")


@dataclass(frozen=True)
class IKObstacle:
    """A box the hands must avoid: `half_size` (3,) [m]; its pose is set per solve."""

    name: str
    half_size: tuple[float, float, float]


def robot_only_spec(spec: mujoco.MjSpec, obstacles: tuple[IKObstacle, ...] = ()) -> mujoco.MjSpec:
    """The robot with the floating base and legs removed and the pelvis at the origin."""
    spec = spec.copy()
    for act in list(spec.actuators):
        spec.delete(act)
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    for key in list(spec.keys):
        spec.delete(key)
    for eq in list(spec.equalities):
        spec.delete(eq)
    for joint in list(spec.joints):
        if joint.type == mujoco.mjtJoint.mjJNT_FREE or joint.name in LEG_JOINTS:
            spec.delete(joint)
    pelvis = spec.body("pelvis")
    if pelvis is None:
        raise ConfigError("robot description has no body named 'pelvis'")
    pelvis.pos = [0.0, 0.0, 0.0]
    pelvis.quat = [1.0, 0.0, 0.0, 0.0]
    for ob in obstacles:
        body = spec.worldbody.add_body(name=f"obstacle_{ob.name}", mocap=True, pos=[0, 0, -10.0])
        body.add_geom(
            name=f"obstacle_{ob.name}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(ob.half_size),
            contype=1,
            conaffinity=1,
        )
    return spec


class ArmWaistIK:
    """mink IK for arms and waist.

    robot_spec: the G1 `MjSpec` (the built-in description when None; pass the user's
    `--robot-xml` spec for a custom robot). dt: IK step [s] (50 Hz: 0.02).
    palm_position_cost, palm_orientation_cost: FrameTask costs [1/m], [1/rad].
    posture_cost: per-joint cost pulling toward the posture target (waist high so the head
    gizmo's waist command wins; arms low, only to resolve the redundancy).
    min_distance: clearance kept between hands and torso/obstacles [m].
    """

    def __init__(
        self,
        robot_spec: mujoco.MjSpec | None = None,
        *,
        dt: float = 0.02,
        solver: str = "daqp",
        palm_position_cost: float = 1.0,
        palm_orientation_cost: float = 0.3,
        waist_posture_cost: float = 5.0,
        arm_posture_cost: float = 1e-2,
        min_distance: float = 0.01,
        obstacles: tuple[IKObstacle, ...] = (),
    ) -> None:
        if dt <= 0 or not np.isfinite(dt):
            raise ConfigError("ArmWaistIK.dt must be positive")
        if robot_spec is None:
            from hmc_app.robot.g1_description import build_g1_spec

            robot_spec = build_g1_spec()
        self.obstacles = tuple(obstacles)
        self.model = robot_only_spec(robot_spec, self.obstacles).compile()
        m = self.model
        names = tuple(m.joint(i).name for i in range(m.njnt))
        missing = [j for j in UPPER_BODY_JOINTS if j not in names]
        if missing:
            raise ConfigError(f"robot description lacks upper-body joints {missing}")
        self._qadr = np.array([m.joint(j).qposadr[0] for j in UPPER_BODY_JOINTS])
        self._dadr = np.array([m.joint(j).dofadr[0] for j in UPPER_BODY_JOINTS])
        self.dt = float(dt)
        self.solver = solver
        self.configuration = mink.Configuration(m)
        self.palm_tasks = [
            mink.FrameTask(
                site, "site", position_cost=palm_position_cost, orientation_cost=palm_orientation_cost, lm_damping=1e-3
            )
            for site in PALM_SITES
        ]
        cost = np.zeros(m.nv)
        cost[self._dadr] = arm_posture_cost
        cost[self._dadr[:3]] = waist_posture_cost
        self.posture_task = mink.PostureTask(m, cost=cost)
        body = [g for g in TORSO_GEOMS if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) >= 0]
        hands = [[g for g in hand if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) >= 0] for hand in HAND_GEOMS]
        pairs = [(hands[0] + hands[1], body)]
        if self.obstacles:
            pairs.append((hands[0] + hands[1], [f"obstacle_{o.name}" for o in self.obstacles]))
        pairs.append((hands[0], hands[1]))
        self.limits = [
            mink.ConfigurationLimit(m),
            mink.CollisionAvoidanceLimit(
                m, pairs, minimum_distance_from_collisions=min_distance, collision_detection_distance=0.15
            ),
            # Bounds each step (<= 2 rad/s * 20 ms per joint), so no single step can jump past
            # a collision pair that was still beyond the detection distance.
            mink.VelocityLimit(m, {j: (1.0 if j in UPPER_BODY_JOINTS[:3] else 2.0) for j in UPPER_BODY_JOINTS}),
        ]
        self._mocap = {o.name: m.body(f"obstacle_{o.name}").mocapid[0] for o in self.obstacles}
        self._q_posture = np.zeros(m.nq)
        self.reset(np.zeros(len(UPPER_BODY_JOINTS)))

    # -- state ---------------------------------------------------------------------------
    def reset(self, q: np.ndarray) -> None:
        """Set the IK configuration (and the posture target) to `q` (17,) [rad]."""
        q = np.asarray(q, dtype=float)
        if q.shape != (len(UPPER_BODY_JOINTS),) or not np.isfinite(q).all():
            raise ConfigError("ArmWaistIK.reset takes 17 finite joint angles")
        full = self.configuration.q.copy()
        lo, hi = self.model.jnt_range[[self.model.joint(j).id for j in UPPER_BODY_JOINTS]].T
        full[self._qadr] = np.clip(q, lo + 1e-6, hi - 1e-6)
        self._q_posture = full.copy()
        self.configuration.update(full)
        self.posture_task.set_target(full)
        for h in range(2):
            self.palm_tasks[h].set_target(self.configuration.get_transform_frame_to_world(PALM_SITES[h], "site"))

    @property
    def q(self) -> np.ndarray:
        """The IK's joint angles (17,) [rad], `UPPER_BODY_JOINTS` order."""
        return self.configuration.q[self._qadr].copy()

    def palm_pose(self, hand: int) -> tuple[np.ndarray, np.ndarray]:
        """Palm position (3,) and rotation (3, 3) in the pelvis frame at the IK's configuration."""
        d = self.configuration.data
        sid = self.model.site(PALM_SITES[hand]).id
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()

    def set_obstacle_pose(self, name: str, position, rotation=None) -> None:
        """Pose of an obstacle box in the pelvis frame."""
        mid = self._mocap[name]
        d = self.configuration.data
        d.mocap_pos[mid] = np.asarray(position, dtype=float)
        if rotation is not None:
            quat = np.zeros(4)
            mujoco.mju_mat2Quat(quat, np.asarray(rotation, dtype=float).reshape(9))
            d.mocap_quat[mid] = quat

    # -- solve ---------------------------------------------------------------------------
    def solve(
        self,
        palm_position: np.ndarray,
        palm_rotation: np.ndarray,
        *,
        waist: np.ndarray | None = None,
        arm_posture: np.ndarray | None = None,
        iterations: int = 2,
        tolerance: float = 1e-4,
    ) -> np.ndarray:
        """Joint targets (17,) [rad] for palm targets (2, 3) [m] and (2, 3, 3) in the pelvis
        frame. waist: waist posture target (3,) [rad] (yaw, roll, pitch); arm_posture:
        (14,) arm posture target for the redundancy (default: the posture at `reset`)."""
        p = np.asarray(palm_position, dtype=float)
        r = np.asarray(palm_rotation, dtype=float)
        if p.shape != (2, 3) or r.shape != (2, 3, 3) or not (np.isfinite(p).all() and np.isfinite(r).all()):
            raise ConfigError("ArmWaistIK.solve takes finite palm positions (2, 3) and rotations (2, 3, 3)")
        target = self._q_posture.copy()
        if waist is not None:
            target[self._qadr[:3]] = np.asarray(waist, dtype=float)
        if arm_posture is not None:
            target[self._qadr[3:]] = np.asarray(arm_posture, dtype=float)
        self.posture_task.set_target(target)
        for h in range(2):
            self.palm_tasks[h].set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(r[h]), p[h]))
        tasks = [*self.palm_tasks, self.posture_task]
        cfg = self.configuration
        for _ in range(max(1, int(iterations))):
            v = mink.solve_ik(cfg, tasks, self.dt, self.solver, damping=1e-3, limits=self.limits)
            cfg.integrate_inplace(v, self.dt)
            if max(np.linalg.norm(t.compute_error(cfg)[:3]) for t in self.palm_tasks) < tolerance:
                break
        return self.q
