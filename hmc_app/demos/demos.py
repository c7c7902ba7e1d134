"""Scripted demonstrations in bulk: episodes in parallel worker processes, success rates.

`run_episode` runs one scripted episode through a `ControlSession` (the same loop as
teleoperation) and returns an `EpisodeResult`; when an output directory is given and the
recorder (`hmc_app.record.EpisodeRecorder`) is installed, the episode is written there as
MCAP through it. With a `PushConfig` (`hmc_app.demos.hand_pushes`), random pushes on the
hands disturb the episode while the expert's labels stay its own (DART-style data).
`run_demos` runs many episodes, episode i with seed `seed + i`, in `workers` processes
with a tqdm progress bar, and `format_rates` prints the success rate and, per stage flag,
the fraction of episodes that reached it.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hmc_app.control import EXPERTS
from hmc_app.control.meta_controller import MetaControllerConfig
from hmc_app.demos.hand_pushes import HandPushes, PushConfig
from hmc_app.demos.scripted_expert import COMMAND_EVERY, KINDS, PhaseChange, ScriptedExpert
from hmc_app.errors import ConfigError, HmcError, SimulationInstabilityError, UnknownNameError
from hmc_app.job_runner import Backend, run_jobs
from hmc_app.sim.tasks import TASKS, VARIATIONS

__all__ = [
    "EXPERT_CLASSES",
    "EpisodeResult",
    "check_episode_names",
    "expert_class",
    "make_expert",
    "run_episode",
    "run_demos",
    "camera_process_wanted",
    "recorder_available",
]

#: Task name -> "module:Class" of its scripted expert.
EXPERT_CLASSES: dict[str, str] = {
    "wipe_table": "hmc_app.demos.wipe_table_expert:WipeTableExpert",
    "lift_bottle": "hmc_app.demos.lift_bottle_expert:LiftBottleExpert",
    "open_drawer": "hmc_app.demos.open_drawer_expert:OpenDrawerExpert",
}
#: Seconds the script keeps holding after its last segment before the episode is cut.
_TAIL = 4.0


@dataclass(frozen=True)
class EpisodeResult:
    """One episode: task, kind, variation, seed; success; failure reason (None, a task
    failure, "timeout", "script finished", "stopped: ..." (stop_on) or "unstable: ..."); stages reached; duration
    [s of simulated time]; wall [s]; path of the recording (None when not recorded);
    metrics: the task's final metrics; modality_ticks: control ticks per modality id;
    phases: the script's segments the episode entered, in order; script_finished: whether
    the script played its last segment to the end; pushes: how many hand pushes started;
    transitions: the script's phase changes (`PhaseChange`: time, phase, expert, cause);
    phase_tracking: per phase entered, the mean distance [m] between the commanded and the
    measured palm positions (both hands; over the phase's command ticks), the operator's
    tracking error."""

    task: str
    kind: str
    variation: str
    seed: int
    success: bool
    failure: str | None
    stages: dict[str, bool]
    duration: float
    wall: float
    path: str | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    modality_ticks: tuple[int, ...] = (0, 0, 0, 0)
    phases: tuple[str, ...] = ()
    script_finished: bool = False
    pushes: int = 0
    transitions: tuple[PhaseChange, ...] = ()
    phase_tracking: dict[str, float] = field(default_factory=dict)

    def phase_durations(self) -> dict[str, float]:
        """Seconds [simulated] spent in each phase entered (the last one up to the episode's end)."""
        out: dict[str, float] = {}
        ends = [c.time for c in self.transitions[1:]] + [self.duration]
        for change, end in zip(self.transitions, ends, strict=True):
            out[change.phase] = out.get(change.phase, 0.0) + end - change.time
        return out


def check_episode_names(task: str, kind: str, variation: str) -> None:
    """Raises `UnknownNameError` naming the valid choices for an unknown task, kind or variation."""
    if task not in TASKS:
        raise UnknownNameError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    if kind not in KINDS:
        raise UnknownNameError(f"unknown expert kind {kind!r}; valid: {', '.join(KINDS)}")
    if variation not in VARIATIONS:
        raise UnknownNameError(f"unknown variation {variation!r}; valid: {', '.join(VARIATIONS)}")


def expert_class(task: str) -> type[ScriptedExpert]:
    """The scripted expert class of `task` (its `PHASES` table without an episode)."""
    if task not in EXPERT_CLASSES:
        raise UnknownNameError(f"unknown task {task!r}; valid: {', '.join(EXPERT_CLASSES)}")
    module, cls = EXPERT_CLASSES[task].split(":")
    return getattr(importlib.import_module(module), cls)


def make_expert(
    task: str,
    kind: str,
    *,
    seed: int = 0,
    noise_scale: float = 1.0,
    phase_experts: Mapping[str, str] | None = None,
) -> ScriptedExpert:
    """The scripted expert of `task` of `kind` for episode `seed` (phase_experts: see
    `ScriptedExpert`)."""
    return expert_class(task)(kind, seed=seed, noise_scale=noise_scale, phase_experts=phase_experts)


def recorder_available() -> bool:
    """Whether the MCAP recorder (`hmc_app.record.EpisodeRecorder`) is installed."""
    try:
        return hasattr(importlib.import_module("hmc_app.record"), "EpisodeRecorder")
    except ModuleNotFoundError:
        return False


def run_episode(
    task: str,
    kind: str,
    variation: str = "seen",
    seed: int = 0,
    *,
    out: str | Path | None = None,
    max_time: float | None = None,
    stop_on: str | None = None,
    noise_scale: float = 1.0,
    listener: Callable | None = None,
    camera_every: int = 0,
    push: PushConfig | None = None,
    on_session: Callable[[Any], object] | None = None,
    controller: MetaControllerConfig | None = None,
    phase_experts: Mapping[str, str] | None = None,
    camera_process: bool = False,
) -> EpisodeResult:
    """Run one scripted episode. out: directory for the MCAP recording (skipped when the
    recorder is not installed); max_time: cut the episode after this much simulated time
    [s] (default: the task's time limit); stop_on: end as soon as this stage flag is set
    (tests); listener: an extra `TickRecord` listener; camera_every: control ticks between
    head-camera images in the recording (0: none; 50: 10 Hz); push: random pushes on the
    hands (None or force 0: none), drawn from the episode seed; on_session: called once with
    the episode's `ControlSession` before the first tick (benchmarks read its simulator's
    ground truth); controller: the HMC-Controller's configuration (default: its defaults);
    phase_experts: multi kind only, phases run by another expert than the task's phase
    table says (see `ScriptedExpert`); camera_process: render the head camera in a process
    of its own (`CameraProcess`) while the loop runs on, for a machine with a core to
    spare (the recording is the same: every frame is MuJoCo's render of its tick's state,
    stamped with its tick's time, and the last ones are waited for at the end).

    The recording carries the script's phase plan (metadata ``phase_plan``: JSON, per
    phase its expert and the sensed event that ends it) and a ``phase`` event at every
    phase change (phase, expert, cause)."""
    from hmc_app.session import ControlSession
    from hmc_app.sim.simulation import Simulation

    check_episode_names(task, kind, variation)
    wall0 = time.perf_counter()
    sim = Simulation(task, variation=variation, seed=seed)
    session = ControlSession(
        sim,
        camera_every=camera_every,
        config=controller or MetaControllerConfig(),
        camera_process=bool(camera_process and camera_every > 0),
    )
    expert = make_expert(task, kind, seed=seed, noise_scale=noise_scale, phase_experts=phase_experts)
    modality_ticks = np.zeros(4, dtype=int)
    session.listeners.append(
        lambda rec: modality_ticks.__setitem__(
            rec.command.modality if rec.command is not None else 0,
            modality_ticks[rec.command.modality if rec.command is not None else 0] + 1,
        )
    )
    if listener is not None:
        session.listeners.append(listener)
    if on_session is not None:
        on_session(session)
    expert.reset(session)
    recorder = None
    path = None
    if out is not None and recorder_available():
        from hmc_app.demos.scripted_expert import PERCEPTION_NOISE
        from hmc_app.record import EpisodeMeta, EpisodeRecorder

        Path(out).mkdir(parents=True, exist_ok=True)
        path = str(Path(out) / f"{task}_{kind}_{variation}_{seed:05d}.mcap")
        meta = EpisodeMeta.from_session(
            session,
            source="scripted",
            operator=f"{type(expert).__name__}:{kind}",
            extra={
                "expert_kind": kind,
                "perception_noise_m": repr(PERCEPTION_NOISE * noise_scale),
                "phase_plan": json.dumps(expert.plan()),
                **({"phase_experts": json.dumps(expert.phase_experts)} if expert.phase_experts else {}),
                **_push_meta(push),
            },
        )
        recorder = EpisodeRecorder(path, meta=meta, overwrite=True)
        session.listeners.append(recorder.on_tick)
    limit = sim.task.time_limit if max_time is None else min(max_time, sim.task.time_limit)
    pushes = HandPushes(push, seed, limit) if push is not None and push.enabled else None
    push_bodies = HandPushes.body_names(sim.model) if pushes is not None else ()
    pushed = np.zeros((2, 3))
    n_pushes = 0
    status = sim.task_status()
    failure: str | None = None
    finished_at: float | None = None
    stopped = False
    last_modality = -1
    logged = 0  # phase changes written as events
    gave_up_logged = False
    tracking: dict[str, list[float]] = {}  # phase -> [sum of errors, count]
    tick = 0
    try:
        while True:
            if tick % COMMAND_EVERY == 0:
                cmd = expert.act(session)
                if recorder is not None:
                    for change in expert.transitions[logged:]:
                        recorder.event("phase", phase=change.phase, expert=change.expert, cause=change.cause)
                logged = len(expert.transitions)
                if recorder is not None and expert.gave_up is not None and not gave_up_logged:
                    recorder.event("gave_up", phase=expert.phase, why=expert.gave_up)
                    gave_up_logged = True
                if recorder is not None and cmd.modality != last_modality:
                    recorder.event("mode", expert=EXPERTS[cmd.modality], phase=expert.phase)
                last_modality = cmd.modality
                err = np.linalg.norm(cmd.targets.palm_position - session.controller.hands.position, axis=1).mean()
                acc = tracking.setdefault(expert.phase or "", [0.0, 0])
                acc[0] += float(err)
                acc[1] += 1
                session.command(cmd)
                if expert.finished and finished_at is None:
                    finished_at = sim.time
            if pushes is not None:
                t = sim.time
                force = pushes.forces(t)
                for h in range(2):
                    if force[h].any() or pushed[h].any():
                        sim.apply_external_force(push_bodies[h], force[h])
                pushed = force
                for _t0, hand, peak in pushes.started_between(t - sim.control_dt, t):
                    n_pushes += 1
                    if recorder is not None:
                        recorder.event(
                            "push", hand=("left", "right")[hand], peak_force_n=peak, duration_s=pushes.config.duration
                        )
            rec = session.step()
            tick += 1
            if rec.task is not None:
                status = rec.task
                if status.success or status.failure is not None:
                    break
                if stop_on is not None and status.stages.get(stop_on):
                    stopped = True
                    break
            if sim.time >= limit:
                break
            if finished_at is not None and sim.time - finished_at > _TAIL:
                break
    except SimulationInstabilityError as exc:
        failure = f"unstable: {exc}"
    if failure is None:
        status = sim.task_status()
        if status.failure is not None:
            failure = status.failure
        elif stopped and not status.success:
            failure = f"stopped: stage {stop_on} reached"
        elif not status.success:
            if expert.gave_up is not None:
                failure = f"script gave up: {expert.gave_up}"
            else:
                failure = "timeout" if sim.time >= limit - 1e-9 else "script finished"
    success = failure is None and status.success
    late_frames = session.robot.finish_camera()  # the camera process's last frames
    if recorder is not None:
        for shot, image in late_frames:
            recorder.add_image(shot, image)
        path = str(recorder.close(success=success, stages=dict(status.stages)))
    session.robot.close()  # the head camera's GL context, now, not when another episode's is current
    return EpisodeResult(
        task,
        kind,
        variation,
        int(seed),
        bool(success),
        failure,
        dict(status.stages),
        float(sim.time),
        time.perf_counter() - wall0,
        path,
        {k: float(v) for k, v in status.metrics.items()},
        tuple(int(x) for x in modality_ticks),
        tuple(expert.phases),
        bool(expert.finished),
        n_pushes,
        tuple(expert.transitions),
        {k: v[0] / v[1] for k, v in tracking.items() if v[1]},
    )


def _push_meta(push: PushConfig | None) -> dict[str, str]:
    if push is None or not push.enabled:
        return {}
    return {
        "push_force_n": repr(push.force),
        "push_rate_hz": repr(push.rate),
        "push_duration_s": repr(push.duration),
        "push_start_s": repr(push.start),
        "push_hands": push.hands,
    }


def camera_process_wanted(choice: str, backend: Backend) -> bool:
    """--camera-process: 'yes', 'no', or 'auto' (yes for local workers that leave a core of
    the machine free; no on Ray, whose scheduler counts only the worker's own CPU)."""
    if choice == "auto":
        return backend.name == "local" and (os.cpu_count() or 1) > backend.workers
    return choice == "yes"


def _worker(args: tuple) -> EpisodeResult:
    task, kind, variation, seed, out, camera_every, push, camera_process = args
    try:
        return run_episode(
            task, kind, variation, seed, out=out, camera_every=camera_every, push=push, camera_process=camera_process
        )
    except HmcError as exc:  # a failed episode is a result, not a crash of the whole batch
        return EpisodeResult(task, kind, variation, int(seed), False, f"error: {exc}", {}, 0.0, 0.0)


def run_demos(
    task: str,
    kind: str,
    variation: str,
    episodes: int,
    *,
    out: str | Path | None = None,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    camera_every: int = 0,
    push: PushConfig | None = None,
    backend: Backend | None = None,
    camera_process: bool = False,
) -> list[EpisodeResult]:
    """`episodes` scripted episodes (seeds `seed`, `seed + 1`, ...) on `backend` (default:
    `workers` local processes; see `hmc_app.job_runner`), with a progress bar on stderr,
    each with `push` and `camera_process` (see `run_episode`). Results in seed order."""
    check_episode_names(task, kind, variation)
    if episodes < 1:
        raise ConfigError("--episodes must be at least 1")
    if camera_every < 0:
        raise ConfigError("--camera-every must be >= 0")
    backend = backend or Backend("local", workers)
    from tqdm import tqdm

    jobs = [
        (task, kind, variation, seed + i, None if out is None else str(out), int(camera_every), push, camera_process)
        for i in range(episodes)
    ]
    bar = tqdm(total=episodes, desc=f"{task} {kind} {variation}", unit="ep", disable=not progress, file=sys.stderr)
    done: list[EpisodeResult] = []

    def tick(result: EpisodeResult) -> None:
        done.append(result)
        bar.update(1)
        bar.set_postfix(success=f"{sum(r.success for r in done)}/{len(done)}")

    try:
        results = run_jobs(_worker, jobs, backend, on_result=tick)
    finally:
        bar.close()
    return sorted(results, key=lambda r: r.seed)
