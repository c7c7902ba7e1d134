"""`hmc bench sim`: cost of the simulation per task scene, on one core.

For each task: the raw `mj_step` time, the time of one 500 Hz control tick with a PD hold
through `RobotInterface` (read state, write command, step), and the headless real-time
factor (control period / tick time).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from hmc_app.bench import TICKS
from hmc_app.robot.robot_interface import MotorCommand
from hmc_app.sim.sim_robot import SimRobot
from hmc_app.sim.simulation import DEFAULT_HOLD_KD, DEFAULT_HOLD_KP, Simulation
from hmc_app.sim.tasks import TASKS

__all__ = ["SimBenchResult", "bench_sim", "format_sim_bench", "time_per_call"]


@dataclass(frozen=True)
class SimBenchResult:
    """Times in microseconds per call; real_time_factor = simulated / wall time."""

    task: str
    mj_step_us: float
    tick_us: float
    real_time_factor: float


def time_per_call(fn, n: int) -> float:
    """Microseconds per call of `fn`, best of seven blocks of `n` calls."""
    # Best of seven blocks: the least disturbed by other work on the machine.
    best = np.inf
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def bench_sim(
    tasks: list[str] | None = None, *, ticks: int = TICKS, robot_xml: str | None = None
) -> list[SimBenchResult]:
    return [_bench_sim_task(name, ticks, robot_xml) for name in tasks or list(TASKS)]


def _bench_sim_task(name: str, ticks: int, robot_xml: str | None) -> SimBenchResult:
    sim = Simulation(name, robot_xml=robot_xml)
    model, data = sim.model, sim.data
    scratch = mujoco.MjData(model)
    scratch.qpos[:] = data.qpos
    scratch.ctrl[:] = data.ctrl
    step_us = time_per_call(lambda: mujoco.mj_step(model, scratch), ticks)

    robot = SimRobot(sim)
    hold = MotorCommand.hold(robot.read().q, kp=DEFAULT_HOLD_KP, kd=DEFAULT_HOLD_KD)

    def tick() -> None:  # what a PD-hold loop on the robot does each 2 ms
        robot.read()
        robot.write(hold)
        robot.step()

    tick_us = time_per_call(tick, ticks)
    return SimBenchResult(name, step_us, tick_us, sim.control_dt * 1e6 / tick_us)


def format_sim_bench(results: list[SimBenchResult]) -> str:
    lines = ["| task | mj_step (us) | PD-hold tick: read, write, step (us) | real-time factor |", "|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r.task} | {r.mj_step_us:.1f} | {r.tick_us:.1f} | {r.real_time_factor:.1f}x |")
    return "\n".join(lines)
