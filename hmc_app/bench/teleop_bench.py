"""`hmc bench teleop`: IK cost, scene update rate, gizmo-to-robot latency.

* IK: `ArmWaistIK.solve` time per 50 Hz operator tick while both hand targets move on
  circles (headless lockstep, wipe_table: torso and table collision pairs active).
* Scene: the page's render-loop rate and the simulation rate while the sim runs in real
  time with the app serving (no browser attached; the scene messages are still built),
  then the same with the head-camera panel on (its images rendered on the simulation
  thread, encoded and sent by the render loop) and the panel's frame rate.
* Latency: a 5 cm step of a hand target, as a gizmo callback sets it, to (a) the first
  control tick whose command carries it, (b) the palm having moved 1 mm toward it (the
  robot state reflecting it) and (c) 5 mm (most of it is the arm accelerating).
* Loop timing: the simulation thread's tick compute time (99th percentile) and its late
  ticks (begun more than one 2 ms period behind the wall clock) over the scene interval,
  with no client, then while a recording runs (the head camera at 25 Hz, rendered off the
  loop); with ``tab=True`` also with a headless Chromium tab showing the page
  (`hmc_app.bench.remote_page`: the tab's Playwright client in a child process, as an
  operator's browser is outside the app's process).
Goals: IK under 1 ms, a scene rate of 30 Hz or more, a latency under 50 ms, a tick p99
within the 2 ms period.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from hmc_app.teleop.address import free_port
from hmc_app.teleop.loop_priority import LOOP_PRIORITY

__all__ = ["bench_teleop", "format_teleop_bench"]


def _loop_timing(runner, seconds: float) -> dict:
    """The runner's tick compute time p99 [ms] and late ticks over the next `seconds`."""
    ticks0, late0 = runner.ticks_run, runner.late_ticks
    time.sleep(seconds)
    n = runner.ticks_run - ticks0
    return {"ticks": n, "late": runner.late_ticks - late0, "tick_p99_ms": runner.tick_p99_ms(n)}


def _tab_timing(app, seconds: float) -> dict:
    """`_loop_timing` while one headless Chromium tab shows the page (opened, its canvas
    drawn and its camera reported first)."""
    from hmc_app.bench.page_driver import BROWSER_NICE, TAB_VIEWPORT, open_tab, sync_playwright_for
    from hmc_app.bench.remote_page import RemotePage

    sync_playwright_for("hmc bench teleop --tab")
    with tempfile.TemporaryDirectory() as tmp, RemotePage(tmp, viewport=TAB_VIEWPORT, nice=BROWSER_NICE) as page:
        open_tab(app, page)
        time.sleep(2.0)  # the scene's first full send is over
        return _loop_timing(app.engine.runner, seconds)


def bench_teleop(
    *,
    task: str = "wipe_table",
    ik_ticks: int = 250,
    scene_seconds: float = 4.0,
    steps: int = 5,
    tab: bool = False,
    loop_priority: int = LOOP_PRIORITY,
) -> dict:
    from hmc_app.teleop.app import TeleopApp
    from hmc_app.teleop.engine import TeleopEngine

    engine = TeleopEngine(task, realtime=False)
    engine.operator.set_mode("cartesian_impedance")
    engine.advance(0.2)
    p0, _ = engine.operator.hand_targets()
    ik_times = []
    for i in range(ik_ticks):
        phase = 2 * np.pi * i / 100
        for h, sign in enumerate((1, -1)):
            engine.set_hand_target(
                h, p0[h] + 0.05 * np.array([np.cos(phase) - 1, sign * np.sin(phase), 0.5 * np.sin(phase)])
            )
        engine.runner.advance(0.02)
        engine.operator_tick()
        ik_times.append(engine.ik_seconds)
    ik = np.array(ik_times[10:]) * 1e3

    tmp = tempfile.TemporaryDirectory()
    app = TeleopApp(task, port=free_port(), drive_without_client=True, recordings=tmp.name, loop_priority=loop_priority)
    app.start()
    try:
        time.sleep(1.0)
        loop = {"no client": _loop_timing(app.engine.runner, scene_seconds)}
        priority = app.engine.runner.priority_status
        render_hz, sim_hz = app.render_rate.rate, app.engine.runner.sim_rate
        app.recording.start("bench")  # the head camera at the recording's rate, off the loop
        time.sleep(1.0)
        loop["no client, recording"] = _loop_timing(app.engine.runner, scene_seconds)
        app.recording.discard()
        if tab:
            loop["one Chromium tab"] = _tab_timing(app, scene_seconds)
        app.camera.set_shown(True)  # the head-camera panel on: its renders on the simulation thread
        frames0, t_cam = app.camera.frames, time.perf_counter()
        time.sleep(scene_seconds)
        camera = {
            "camera_render_hz": float(app.render_rate.rate),
            "camera_sim_hz": float(app.engine.runner.sim_rate),
            "camera_hz": (app.camera.frames - frames0) / (time.perf_counter() - t_cam),
        }
        app.camera.set_shown(False)
        time.sleep(1.0)
        cmd_lat, start_lat, move_lat = [], [], []
        e = app.engine
        for k in range(steps):
            start_palm = e.snapshot().palm_pos[0].copy()
            target = start_palm + np.array([0.05, 0.0, 0.0]) * (1 if k % 2 == 0 else -1)
            t0 = time.perf_counter()
            e.set_hand_target(0, target)
            t_cmd = t_start = t_move = None
            while time.perf_counter() - t0 < 2.0 and (t_cmd is None or t_move is None):
                rec = e.session.last
                if t_cmd is None and rec is not None and rec.command is not None:
                    r, x = e.snapshot().pelvis_rot, e.snapshot().pelvis_pos
                    if np.linalg.norm(rec.command.targets.palm_position[0] - r.T @ (target - x)) < 0.01:
                        t_cmd = time.perf_counter() - t0
                moved = (e.snapshot().palm_pos[0] - start_palm) @ (target - start_palm) / 0.05
                if t_start is None and moved > 0.001:
                    t_start = time.perf_counter() - t0
                if t_move is None and moved > 0.005:
                    t_move = time.perf_counter() - t0
                time.sleep(0.0005)
            cmd_lat.append(t_cmd if t_cmd is not None else np.nan)
            start_lat.append(t_start if t_start is not None else np.nan)
            move_lat.append(t_move if t_move is not None else np.nan)
            time.sleep(1.0)
        breakdown = e.latency.medians()
    finally:
        app.stop()
        tmp.cleanup()
    return {
        "task": task,
        "ik_ms_mean": float(ik.mean()),
        "ik_ms_p95": float(np.percentile(ik, 95)),
        "render_hz": float(render_hz),
        "sim_hz": float(sim_hz),
        "command_latency_ms": float(np.nanmedian(cmd_lat) * 1e3),
        "response_latency_ms": float(np.nanmedian(start_lat) * 1e3),
        "motion_latency_ms": float(np.nanmedian(move_lat) * 1e3),
        **camera,
        "breakdown_ms": breakdown,
        "loop": loop,
        "loop_priority": priority,
    }


def format_teleop_bench(r: dict) -> str:
    rows = [
        ("IK solve per 50 Hz tick (mean / p95)", f"{r['ik_ms_mean']:.2f} / {r['ik_ms_p95']:.2f} ms", "< 1 ms"),
        ("scene update rate (sim in real time)", f"{r['render_hz']:.0f} Hz (sim {r['sim_hz']:.0f} Hz)", ">= 30 Hz"),
        (
            "with the head-camera panel on",
            f"{r['camera_render_hz']:.0f} Hz (sim {r['camera_sim_hz']:.0f} Hz, camera {r['camera_hz']:.1f} Hz)",
            "sim 500 Hz",
        ),
        ("gizmo update -> command in force (median)", f"{r['command_latency_ms']:.0f} ms", ""),
        ("gizmo update -> palm moved 1 mm (median)", f"{r['response_latency_ms']:.0f} ms", "< 50 ms"),
        ("gizmo update -> palm moved 5 mm (median)", f"{r['motion_latency_ms']:.0f} ms", ""),
    ]
    b = r.get("breakdown_ms")
    if b:
        rows.append(
            (
                "the same moves, stage by stage (median, from the gizmo update)",
                f"IK {b['ik']:.0f} ms, command {b['command']:.0f} ms, torque {b['torque']:.0f} ms, "
                f"on screen {b['on_screen']:.0f} ms",
                "",
            )
        )
    for who, t in r.get("loop", {}).items():
        rows.append(
            (
                f"loop tick compute time p99, late ticks ({who})",
                f"{t['tick_p99_ms']:.2f} ms, {t['late']} of {t['ticks']}",
                "<= 2 ms",
            )
        )
    out = [f"hmc bench teleop ({r['task']})", "| measure | value | goal |", "|---|---|---|"]
    if "loop_priority" in r:
        rows.append(("the loop thread's scheduling", r["loop_priority"], "SCHED_FIFO"))
    out += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(out)


if __name__ == "__main__":
    print(format_teleop_bench(bench_teleop()))
