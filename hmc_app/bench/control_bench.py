"""`hmc bench control`: the cost of one full HMC-Controller tick beside `mj_step`.

One tick is everything the meta-controller does at 500 Hz: the robot-side model's terms
(kinematics, palm Jacobians, gravity, momentum and C^T dq), palm kinematics, the momentum
observer and palm wrench, all four experts (weights 1/4 each), blend,
filters and safety, and building the `MotorCommand` and status. It is timed on a fixed
state from the scene (the controller's cost does not depend on the physics), next to
`mj_step` of the same scene, both in this process and as the best of seven blocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from hmc_app.bench import TICKS
from hmc_app.bench.sim_bench import time_per_call
from hmc_app.control import EXPERTS, ControlTargets, ExpertProfiles, MetaController
from hmc_app.robot.robot_model import RobotModel
from hmc_app.sim.sim_robot import SimRobot
from hmc_app.sim.simulation import Simulation

__all__ = ["ControlBenchResult", "bench_control", "format_control_bench"]


@dataclass(frozen=True)
class ControlBenchResult:
    """Times in microseconds per call; ratio = controller tick / mj_step."""

    task: str
    tick_us: float
    mj_step_us: float
    ratio: float


def bench_control(tasks: list[str], *, ticks: int = TICKS) -> list[ControlBenchResult]:
    return [_bench_control_task(name, ticks) for name in tasks]


def _bench_control_task(name: str, ticks: int) -> ControlBenchResult:
    sim = Simulation(name)
    robot = SimRobot(sim)
    for _ in range(100):
        sim.step()
    state = robot.read()
    mc = MetaController(RobotModel(sim.model))
    mc.step(state)
    targets = ControlTargets(state.q, np.zeros_like(state.q), mc.hands.position.copy(), mc.hands.rotation.copy())
    mc.set_command(targets, ExpertProfiles(), np.full(len(EXPERTS), 1.0 / len(EXPERTS)))
    tick_us = time_per_call(lambda: mc.step(state), ticks)
    scratch = mujoco.MjData(sim.model)
    scratch.qpos[:] = sim.data.qpos
    step_us = time_per_call(lambda: mujoco.mj_step(sim.model, scratch), ticks)
    return ControlBenchResult(name, tick_us, step_us, tick_us / step_us)


def format_control_bench(results: list[ControlBenchResult]) -> str:
    lines = ["| task | meta-controller tick (us) | mj_step (us) | ratio |", "|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.task} | {r.tick_us:.1f} | {r.mj_step_us:.1f} | {r.ratio:.2f} |")
    return "\n".join(lines)
