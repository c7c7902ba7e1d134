"""Scene composition: the robot, a floor, the whole-body stand-in's pelvis target, a task."""

from __future__ import annotations

import mujoco

from hmc_app.robot.g1_description import build_g1_spec
from hmc_app.sim.tasks.task import Task
from hmc_app.sim.whole_body import WholeBodyStandIn

__all__ = ["build_scene", "PHYSICS_DT", "PELVIS_TARGET"]

#: Physics step [s]; one step per 500 Hz control tick.
PHYSICS_DT = 0.002
PELVIS_TARGET = "pelvis_target"


def build_scene(task: Task | None = None, robot_spec: mujoco.MjSpec | None = None) -> mujoco.MjSpec:
    """An `MjSpec` with the G1 (or `robot_spec`), a floor, lights, the pelvis target mocap
    body welded softly to the pelvis, and the task's objects. Physics: 2 ms steps with the
    implicit-in-velocity integrator (`implicitfast`), elliptic friction cones. Off-screen
    rendering (the head camera): 848 x 480 at most, no multisampling."""
    spec = robot_spec if robot_spec is not None else build_g1_spec()
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.visual.global_.offwidth = 848
    spec.visual.global_.offheight = 480
    # No multisampling off screen: the head camera is rendered in software where no GPU is
    # (llvmpipe), and 4x MSAA made a 240 x 424 frame cost 22 ms of CPU instead of 8, a
    # core at the recordings' 25 Hz. The policy sees the frame resized to 96 px, where the
    # anti-aliasing changes a pixel by 0.1-0.4 grey levels on average (of 255).
    spec.visual.quality.offsamples = 0

    world = spec.worldbody
    floor = world.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [6, 6, 0.05]
    floor.rgba = [0.82, 0.8, 0.76, 1]
    floor.friction = [1.0, 0.005, 0.0001]
    for pos, directional in (([0, 0, 3.0], True), ([2.0, -2.0, 2.5], False)):
        light = world.add_light()
        light.pos = pos
        light.dir = [0, 0, -1]
        light.diffuse = [0.6, 0.6, 0.6]
        light.castshadow = False
        light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL if directional else mujoco.mjtLightType.mjLIGHT_SPOT

    target = world.add_body()
    target.name = PELVIS_TARGET
    target.mocap = True
    target.pos = spec.body("pelvis").pos
    weld = spec.add_equality()
    weld.name = "pelvis_soft_weld"
    weld.type = mujoco.mjtEq.mjEQ_WELD
    weld.objtype = mujoco.mjtObj.mjOBJ_BODY
    weld.name1 = "pelvis"
    weld.name2 = PELVIS_TARGET
    # anchor (3), relative position (3), relative quaternion (4), torque scale, spare
    weld.data = [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0]
    weld.solref = [WholeBodyStandIn.weld_timeconst, 1.0]

    if task is not None:
        task.build(spec)
    return spec
