"""`hmc bench pipeline`: where a scripted episode's wall time goes, per control tick.

One scripted episode per task (seed 0, recorded to MCAP in a temporary folder, as
`hmc demos` records) runs with a stage clock around the parts of the loop: each part's
exclusive time per control tick [us] and as a ratio to `mj_step` in the same run, so the
figures compare across machines. The parts:

* mj_step: the physics itself, the floor;
* controller: `MetaController.step` (model, estimator, experts, blend, safety);
* whole body: the lower-body stand-in's step and leg targets;
* thermal: the motor winding model;
* task: the task's own per-step hooks and its status (success checks and metrics);
* ground truth: the contact table of each step (the task reads it too) and the true palm
  contact forces;
* robot read: `RobotInterface.read` (the state's copies), without the camera;
* head camera: rendering the head-camera image (every 20th tick, 25 Hz, averaged over all ticks);
* recorder: the recorder's per-tick hand-over (its writer runs in its own process);
* recorder close: the wait at the episode's end for the writer to catch up and finish the
  file, spread over the episode's ticks;
* other listeners and session: the rest of `ControlSession.step`;
* operator and episode loop: everything outside `ControlSession.step` (the scripted
  expert's script and IK at 50 Hz, the episode loop).

"session tick" sums the parts inside `ControlSession.step` but the camera: controller,
whole body, task, truth, recorder, with no operator and no camera. The stage clock costs
some 0.3 us per timed call, so the episode's real-time factor (simulated / wall time) comes
from three more runs of the same episode without it: one without the camera, one with it
at 25 Hz rendered in the loop, and one with it rendered by a camera process beside the loop
(`run_episode(camera_process=True)`, what `hmc demos` does where a core is free). Last, the recordings' size per robot-second (without and with the camera),
`read_episode`'s time for the one without (the best of three reads) and `build_dataset`'s
time for the one with the camera (one episode, its images resized, one process).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["PipelineRow", "STAGES", "CAMERA_EVERY", "bench_pipeline", "format_pipeline_bench"]

#: The parts of the loop, in table order.
STAGES = (
    "mj_step",
    "controller",
    "whole body",
    "thermal",
    "task",
    "ground truth",
    "robot read",
    "head camera",
    "recorder",
    "recorder close",
    "other listeners and session",
    "operator and episode loop",
)
#: Stages outside the session tick of the floor (no operator, no camera).
_NOT_SESSION = ("head camera", "operator and episode loop")
#: Control ticks between head-camera images in the camera runs (25 Hz at 500 Hz).
CAMERA_EVERY = 20


@dataclass(frozen=True)
class PipelineRow:
    """One task's episode. stage_us: exclusive wall time per control tick [us] of each of
    `STAGES`; mj_step_us: a bare `mj_step` of the scene in a tight loop [us], for reference;
    ticks: control ticks of the instrumented episode; rtf / rtf_camera: simulated over wall
    time of the episode without and with the head camera at 25 Hz; mb_per_second: recording
    size per second of robot time [MB/s] without the camera, mb_per_second_camera with it;
    read_s_per_second: `read_episode` wall time per second of robot time [s/s]; build_s:
    `build_dataset` wall time for the camera run's episode [s]; rtf_camera_process: as
    rtf_camera with the camera rendered by a camera process beside the loop."""

    task: str
    kind: str
    stage_us: dict[str, float]
    mj_step_us: float
    ticks: int
    duration: float
    rtf: float
    rtf_camera: float
    mb_per_second: float
    read_s_per_second: float
    mb_per_second_camera: float = 0.0
    build_s: float = 0.0
    rtf_camera_process: float = 0.0
    success: bool = field(default=False)

    @property
    def session_tick_us(self) -> float:
        return sum(v for k, v in self.stage_us.items() if k not in _NOT_SESSION)


class _StageClock:
    """Exclusive wall time per stage: entering a timed call pauses the stage it was called
    from, so nested calls (mj_step inside the simulator's step) are not counted twice."""

    def __init__(self, outer: str) -> None:
        self.totals: dict[str, float] = {}
        self._stack: list[str] = []
        self._current = outer
        self._since = time.perf_counter()

    def _switch(self, stage: str) -> None:
        now = time.perf_counter()
        self.totals[self._current] = self.totals.get(self._current, 0.0) + now - self._since
        self._current, self._since = stage, now

    def timed(self, stage: str, fn: Callable) -> Callable:
        def call(*args: Any, **kwargs: Any) -> Any:
            self._stack.append(self._current)
            self._switch(stage)
            try:
                return fn(*args, **kwargs)
            finally:
                self._switch(self._stack.pop())

        return call

    def wrap(self, obj: Any, attr: str, stage: str) -> None:
        """Time `obj.attr` (a bound method or a callable attribute) as `stage`."""
        setattr(obj, attr, self.timed(stage, getattr(obj, attr)))

    def restart(self) -> None:
        """Forget what was counted so far (the set-up before the loop)."""
        self.totals.clear()
        self._since = time.perf_counter()

    def finish(self) -> dict[str, float]:
        self._switch(self._current)
        return self.totals


def _instrument(clock: _StageClock, session: Any) -> None:
    sim = session.sim
    clock.wrap(sim, "physics_step", "mj_step")
    clock.wrap(session.controller, "step", "controller")
    clock.wrap(sim.whole_body, "step", "whole body")
    clock.wrap(sim, "_load_legs", "whole body")
    clock.wrap(sim.thermal, "step", "thermal")
    for attr in ("before_step", "after_step"):
        clock.wrap(sim.task, attr, "task")
    clock.wrap(sim, "task_status", "task")
    clock.wrap(sim, "true_palm_forces", "ground truth")
    clock.wrap(sim.contacts, "refresh", "ground truth")  # the contact table the task and the truth read
    clock.wrap(session.robot, "read", "robot read")
    clock.wrap(session.robot, "render_head_camera", "head camera")
    step = session.step
    wrapped: list[bool] = []

    def first_step() -> Any:
        # The recorder joins the listeners after the session is handed out: wrap them at the
        # first tick, when every listener is in place.
        if not wrapped:
            from hmc_app.record import EpisodeRecorder

            for i, fn in enumerate(session.listeners):
                recorder = getattr(fn, "__self__", None)
                if isinstance(recorder, EpisodeRecorder):
                    session.listeners[i] = clock.timed("recorder", fn)
                    clock.wrap(recorder, "close", "recorder close")
                else:
                    session.listeners[i] = clock.timed("other listeners and session", fn)
            wrapped.append(True)
        return step()

    session.step = clock.timed("other listeners and session", first_step)


def bench_pipeline(
    tasks: list[str] | None = None, *, kind: str = "multi", max_time: float | None = None
) -> list[PipelineRow]:
    """One row per task: its seed-0 scripted episode of `kind` (seen), cut at `max_time`
    simulated seconds when given."""
    from hmc_app.sim.tasks import TASKS

    return [_bench_task(task, kind, max_time) for task in tasks or list(TASKS)]


def _bench_task(task: str, kind: str, max_time: float | None) -> PipelineRow:
    import mujoco

    from hmc_app.bench.sim_bench import time_per_call
    from hmc_app.dataset.build import build_dataset
    from hmc_app.demos.demos import run_episode
    from hmc_app.record import read_episode
    from hmc_app.sim.simulation import Simulation

    clock = _StageClock("operator and episode loop")
    ticks: list[int] = []

    def on_session(session: Any) -> None:
        clock.restart()
        _instrument(clock, session)
        session.listeners.append(lambda rec: ticks.append(rec.tick))

    with tempfile.TemporaryDirectory(prefix="hmc-bench-pipeline-") as tmp:
        # An untimed run of the same episode first: the compiled kernels (numba, compiled on
        # a clone's first call, then loaded from its cache) are ready before anything is
        # timed, so a fresh clone's first bench measures the loop, not the compiler.
        run_episode(task, kind, "seen", 0, out=Path(tmp) / "warm-up", max_time=max_time, camera_every=0)
        # clock.totals starts at the session's creation, inside run_episode: the set-up
        # before it (building the scene) is not counted.
        timed = run_episode(
            task, kind, "seen", 0, out=tmp, max_time=max_time, camera_every=CAMERA_EVERY, on_session=on_session
        )
        totals = clock.finish()
        plain, plain_wall = _run_timed(run_episode, task, kind, Path(tmp) / "plain", max_time, 0)
        camera, camera_wall = _run_timed(run_episode, task, kind, Path(tmp) / "camera", max_time, CAMERA_EVERY)
        child, child_wall = _run_timed(
            run_episode, task, kind, Path(tmp) / "child", max_time, CAMERA_EVERY, camera_process=True
        )
        assert plain.path is not None and camera.path is not None
        size = Path(plain.path).stat().st_size
        read_s = min(_wall(read_episode, plain.path) for _ in range(3))
        build_s = _wall(build_dataset, [camera.path], Path(tmp) / "dataset")
        camera_size = Path(camera.path).stat().st_size
    n = max(1, len(ticks))
    stage_us = {s: totals.get(s, 0.0) / n * 1e6 for s in STAGES}
    sim = Simulation(task)
    scratch = mujoco.MjData(sim.model)
    scratch.qpos[:] = sim.data.qpos
    bare = time_per_call(lambda: mujoco.mj_step(sim.model, scratch), 500)
    return PipelineRow(
        task,
        kind,
        stage_us,
        bare,
        len(ticks),
        timed.duration,
        plain.duration / plain_wall,
        camera.duration / camera_wall,
        size / 1e6 / max(plain.duration, 1e-9),
        read_s / max(plain.duration, 1e-9),
        camera_size / 1e6 / max(camera.duration, 1e-9),
        build_s,
        child.duration / child_wall,
        timed.success,
    )


def _wall(fn: Callable, *args: Any) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def _run_timed(
    run_episode: Callable,
    task: str,
    kind: str,
    out: Path,
    max_time: float | None,
    camera_every: int,
    camera_process: bool = False,
):
    """The episode and its wall time [s] from the session's creation to the recording's
    close (the scene's compilation before it is not part of the loop)."""
    start: list[float] = []
    result = run_episode(
        task,
        kind,
        "seen",
        0,
        out=out,
        max_time=max_time,
        camera_every=camera_every,
        camera_process=camera_process,
        on_session=lambda session: start.append(time.perf_counter()),
    )
    return result, max(time.perf_counter() - start[0], 1e-9)


def format_pipeline_bench(rows: list[PipelineRow]) -> str:
    """The stages as rows, tasks as columns: us per tick and the ratio to mj_step."""
    head = "| per control tick | " + " | ".join(f"{r.task} ({r.kind}, {r.duration:.1f} s)" for r in rows) + " |"
    lines = [head, "|---|" + "---|" * len(rows)]

    def cell(us: float, r: PipelineRow) -> str:
        return f"{us:.1f} us ({us / r.stage_us['mj_step']:.2f}x)"

    for s in STAGES:
        lines.append(f"| {s} | " + " | ".join(cell(r.stage_us[s], r) for r in rows) + " |")
    lines.append(
        "| **session tick** (no operator, no camera) | " + " | ".join(cell(r.session_tick_us, r) for r in rows) + " |"
    )
    lines.append("| **whole tick** | " + " | ".join(cell(sum(r.stage_us.values()), r) for r in rows) + " |")
    lines.append("| bare mj_step, tight loop | " + " | ".join(f"{r.mj_step_us:.1f} us" for r in rows) + " |")
    lines.append("| episode real-time factor, no camera | " + " | ".join(f"{r.rtf:.1f}x" for r in rows) + " |")
    lines.append(
        f"| episode real-time factor, camera every {CAMERA_EVERY} ticks | "
        + " | ".join(f"{r.rtf_camera:.1f}x" for r in rows)
        + " |"
    )
    lines.append(
        f"| episode real-time factor, camera every {CAMERA_EVERY} ticks in a camera process | "
        + " | ".join(f"{r.rtf_camera_process:.1f}x" for r in rows)
        + " |"
    )
    lines.append("| recording size per robot-second | " + " | ".join(f"{r.mb_per_second:.2f} MB" for r in rows) + " |")
    lines.append(
        f"| recording size per robot-second, camera every {CAMERA_EVERY} ticks | "
        + " | ".join(f"{r.mb_per_second_camera:.2f} MB" for r in rows)
        + " |"
    )
    lines.append(
        "| read_episode per robot-second | " + " | ".join(f"{r.read_s_per_second * 1e3:.1f} ms" for r in rows) + " |"
    )
    lines.append(
        "| hmc data build, episodes per second (camera run) | "
        + " | ".join(f"{1 / max(r.build_s, 1e-9):.2f}" for r in rows)
        + " |"
    )
    return "\n".join(lines)
