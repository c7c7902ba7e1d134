"""`hmc teleop`: the browser teleoperation page (viser) for the simulated G1.

Threads, and who writes what:

* `hmc-sim` (`SimRunner`): the 500 Hz `ControlSession.step` loop, paced to real time; the
  only writer of MjData. It publishes a pose snapshot after every tick.
* `hmc-operator` (50 Hz): IK and one `OperatorCommand` per tick (`TeleopEngine.page_tick`),
  only while the controlling tab is connected and answers its heartbeat
  (`hmc_app.teleop.heartbeat`). When it closes, or stops answering for `stale_after` (1 s:
  network stall, frozen page), commands stop, and the controller's watchdog takes the arms
  to damping 0.5 s later. When a tab drives again (it answers again, another tab takes
  control, a tab connects), the gizmos are first snapped to the current palm poses and
  the IK to the measured posture, so control resumes without a jump.
* `hmc-heartbeat-<id>` (one per tab, 5 Hz): the heartbeat round trips.
* `hmc-render` (40 Hz): poses the 3D scene from snapshots, force arrows, markers, plots
  (20 Hz), the sliders that follow the operator state (10 Hz) and the status panel (4 Hz).
* viser's worker threads run the widget callbacks; they only call thread-safe setters.

Several tabs: every tab sees the same robot, the same gizmos and the same dashboard (viser's
shared scene and GUI). Any tab can drag a gizmo or change a setting; the last change wins,
and every other tab sees it at once. There is no control lock: who drives is agreed between
the operators (typically one teleoperator on the gizmos, one second operator on the
dashboard). The tab whose input came last is the controlling one, whose heartbeat keeps
the robot driven (see `hmc_app.teleop.heartbeat`); the status panel names it. Anyone who
can reach the port can drive the robot, hence the 127.0.0.1 default.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np
import viser

from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.teleop import loop_safe_event
from hmc_app.teleop.address import DEFAULT_HOST, DEFAULT_PORT, check_port_free
from hmc_app.teleop.camera_panel import CameraPanel
from hmc_app.teleop.collection import EpisodeCollection
from hmc_app.teleop.dashboard import Dashboard, saturation_text
from hmc_app.teleop.engine import OPERATOR_RATE, TeleopEngine
from hmc_app.teleop.gizmos import Gizmos
from hmc_app.teleop.heartbeat import STALE_AFTER, ControlLink, page_script_config, run_heartbeat
from hmc_app.teleop.loop_priority import LOOP_PRIORITY
from hmc_app.teleop.recording import RecordingControl
from hmc_app.teleop.runner import RateMeter
from hmc_app.teleop.scene_view import SceneView
from hmc_app.teleop.web_assets import apply_web_assets, load_web_assets, run_page_script, script_call

__all__ = ["TeleopApp", "RENDER_RATE", "SWITCH_INTERVAL"]

RENDER_RATE = 40.0
#: The interpreter's thread switch interval [s] while the page serves (`TeleopApp.start`).
#: The loop gives the GIL up in every `mj_step` and every sleep; when it wants it back
#: while the IK or the render thread runs Python, it waits up to this long before the
#: holder is made to let go, so a tick's time has up to two such waits in it. Interleaved
#: 8 s runs of the page with a hand target on a circle (no tab), five each: tick p99
#: 1.12-1.85 ms (mean 1.57) at 0.5 ms, 0.84-1.52 (mean 1.21) at 0.1 ms, 0.94-1.60 (mean
#: 1.29) at 0.05 ms.
SWITCH_INTERVAL = 0.0001


class TeleopApp:
    """The page. host, port: where to serve; the scene arguments as `TeleopEngine` takes them.
    `drive_without_client`: send operator commands even with no tab open (benchmarks);
    `stale_after`: seconds without a heartbeat answer after which the controlling tab
    counts as stalled and commands stop; `web_assets`: the page's assets folder (theme,
    logo, favicon, page scripts; default `hmc_app.teleop.web_assets.web_assets_dir()`),
    checked before anything starts (`WebAssetError`)."""

    def __init__(
        self,
        task: str = "wipe_table",
        *,
        variation: str = "seen",
        seed: int = 0,
        robot_xml: str | None = None,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        recordings: str = "recordings",
        drive_without_client: bool = False,
        stale_after: float = STALE_AFTER,
        web_assets: str | Path | None = None,
        loop_priority: int = LOOP_PRIORITY,
    ) -> None:
        check_port_free(host, port)  # before anything starts: viser would move to the next free port
        self.assets = load_web_assets(web_assets)
        self.engine = TeleopEngine(
            task, variation=variation, seed=seed, robot_xml=robot_xml, realtime=True, loop_priority=loop_priority
        )
        self.recording = RecordingControl(self.engine, recordings)
        self.collection = EpisodeCollection(
            self.recording,
            lambda seed: self.reset_scene(self.engine.task_name, self.engine.variation, seed),
            inputs=lambda: self.engine.operator_inputs,
            driven=lambda: self.engine.driven,
        )
        self.drive_without_client = drive_without_client
        loop_safe_event.install()  # before the server makes its message buffers
        self.server = viser.ViserServer(host=host, port=port, label=self.assets.theme.panel_label, verbose=False)
        apply_web_assets(self.server, self.assets)
        self.render_rate = RateMeter()
        self._last_task = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._switch_interval: float | None = None  # the interpreter's, while the page serves
        self.link = ControlLink(stale_after=stale_after)
        self._build_scene()
        self.gizmos = Gizmos(self.server, self.engine)
        self.dashboard = Dashboard(self.server, self)
        with self.server.gui.add_folder("Head camera"):
            self.camera = CameraPanel(self.server.gui, self.engine)
        self.gizmos.on_waist.append(self.dashboard.sync_waist)
        self.gizmos.on_input.append(self.note_input)
        # Every snap of the targets to the hands (button, release, resume, scene reset)
        # moves the gizmos and the waist sliders with it.
        self.engine.on_snap += [self.gizmos.snap, self.dashboard.sync_waist]
        self.engine.on_phase.append(self.recording.phase_event)
        self.engine.on_give_up.append(self.recording.give_up_event)
        self.engine.on_control.append(self.recording.control_event)
        self.engine.on_control.append(lambda owner, cause: self.dashboard.sync_policy_buttons())
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    # -- scene ---------------------------------------------------------------------------------
    def _build_scene(self, reuse: SceneView | None = None) -> None:
        """The 3-D view of the engine's scene: `reuse`, the previous scene's view, keeps
        what the new scene shares with it (`SceneView.rebuild`)."""
        e = self.engine
        markers = getattr(e.sim.task, "marker_geom_ids", None)
        if reuse is None:
            self.scene_view = SceneView(self.server, e.sim.model, e.snapshot(), marker_geoms=markers)
        else:
            reuse.rebuild(e.sim.model, e.snapshot(), marker_geoms=markers)
            self.scene_view = reuse
        e.session.listeners.append(self._on_tick)

    def _on_tick(self, rec) -> None:  # on the 500 Hz loop: keep the task status only
        if rec.task is not None:
            self._last_task = rec.task

    def reset_scene(self, task: str, variation: str, seed: int) -> None:
        self.recording.stop() if self.recording.recording else None
        with self.engine.lock:
            show = self.scene_view.show_truth

            def view() -> None:  # the new scene's view, built while its loop waits
                self._last_task = None
                self._build_scene(reuse=self.scene_view)
                self.scene_view.show_truth = show

            self.engine.rebuild(task, variation, seed, before_start=view)
        self.snap_gizmos()

    def snap_gizmos(self) -> None:
        """Targets, gizmos and waist sliders to where the robot is (`engine.on_snap`)."""
        self.engine.snap_to_hands()

    def set_show_truth(self, show: bool) -> None:
        self.scene_view.show_truth = bool(show)

    # -- clients -------------------------------------------------------------------------------
    @property
    def client_count(self) -> int:
        return len(self.server.get_clients())

    def note_input(self, client_id: int | None) -> None:
        """An operator input from tab `client_id` (gizmo or dashboard): it takes control."""
        self.link.input(client_id)

    def _on_connect(self, client) -> None:
        # Start each tab with a view of the robot and its workspace from the front-left,
        # rather than viser's default far-away camera.
        client.camera.position = (1.6, 1.1, 1.35)
        client.camera.look_at = (0.3, 0.0, 0.7)
        self.link.connect(client.client_id)
        cid = client.client_id
        run_page_script(client, script_call(self.assets.heartbeat_js, page_script_config(cid)))
        t = threading.Thread(
            target=run_heartbeat,
            name=f"hmc-heartbeat-{cid}",
            daemon=True,
            args=(client, self.link, self._stop, lambda: cid in self.server.get_clients()),
        )
        t.start()

    def _on_disconnect(self, client) -> None:
        self.link.disconnect(client.client_id)

    # -- threads -------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the simulation, operator and render threads. While the page serves, the
        interpreter's thread switch interval is `SWITCH_INTERVAL` (0.1 ms instead of 5 ms):
        a thread running Python code keeps the GIL up to that long, and the 500 Hz loop's
        budget is 2 ms a tick (`stop` puts the previous interval back)."""
        if self._switch_interval is None:
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL)
        self.engine.runner.start()
        for target, name in ((self._operator_loop, "hmc-operator"), (self._render_loop, "hmc-render")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        self.camera.close()
        for t in self._threads:
            t.join(timeout=2.0)
        self.engine.runner.stop()
        if self.recording.recording:
            self.recording.stop()
        self.server.stop()
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def _paced(self, rate: float, body) -> None:
        """Call `body(frame)` at `rate` Hz until stopped (late frames do not pile up)."""
        period = 1.0 / rate
        next_t = time.perf_counter()
        frame = 0
        while not self._stop.is_set():
            body(frame)
            frame += 1
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.perf_counter()

    def _operator_loop(self) -> None:
        def tick(_frame: int) -> None:
            if self.engine.runner.error is None:
                try:
                    self.engine.page_tick(self.drive_without_client or self.link.driving(), 1.0 / OPERATOR_RATE)
                except Exception as exc:  # a bad input must not kill the loop; shown in the status
                    self.engine.last_error = f"operator tick: {exc}{_where(exc)}"

        self._paced(OPERATOR_RATE, tick)

    def _render_loop(self) -> None:
        def frame(n: int) -> None:
            try:
                self.render_once(status=n % 10 == 0, plots=n % 2 == 0)
                if n % 4 == 0:
                    self.dashboard.follow()
            except Exception as exc:  # keep rendering; say what went wrong
                self.engine.last_error = f"render: {exc}{_where(exc)}"

        self._paced(RENDER_RATE, frame)

    def render_once(self, *, status: bool = True, plots: bool = True) -> None:
        e = self.engine
        with e.lock:
            snap = e.snapshot()
            rec = e.session.last
            view = self.scene_view
            with self.server.atomic():
                view.update(snap)
                if rec is not None:
                    r = snap.pelvis_rot
                    est_world = rec.palm_wrench_estimate[:, :3] @ r.T
                    view.update_forces(
                        snap,
                        est_world,
                        rec.palm_force_truth,
                        e.session.controller.palm_wrench_conditioning(),
                        e.self_contact.touching(rec.state.q),
                    )
                erased = getattr(e.sim.task, "erased", None)
                view.update_markers(None if erased is None else np.asarray(erased).copy())
            e.latency.scene_sent(snap)  # the update has left for the browsers
            self.render_rate.tick()
            if rec is not None and plots:
                self.dashboard.plots.sample(rec)
            if status:
                self.dashboard.update_status(*self.status_text(rec))
            if self.collection.recording_episode:
                self.collection.note_tick()
            self.camera.update()

    def status_text(self, rec) -> tuple[str, str]:
        e = self.engine
        ctrl = e.session.controller.status
        task = self._last_task
        link = self.link.status()
        lines = [
            f"**{e.task_name}** ({e.variation}, seed {e.seed}) | t = {e.sim.time:.1f} s | "
            f"controller: **{ctrl.mode}** | tabs: {link.tabs}, {link.text()}"
        ]
        if task is not None:
            stages = " ".join(f"[{'x' if v else ' '}] {k}" for k, v in task.stages.items())
            outcome = (
                "**SUCCESS**"
                if task.success
                else (
                    f"failure: {task.failure}" if task.failure else ("timed out" if task.timed_out else "in progress")
                )
            )
            lines.append(f"{outcome} | {stages}")
        phase = e.phase
        if phase is not None:
            change, finished = phase
            since = e.sim.time - change.time
            gave_up = getattr(e.script, "gave_up", None)
            end = f" | script gave up ({gave_up}), holding" if gave_up else " | script done, holding"
            lines.append(
                f"script phase: **{change.phase}** ({change.expert}, {since:.1f} s; began on {change.cause})"
                + (end if finished else "")
            )
        lines.append(e.latency.text())
        rt = e.runner.sim_rate
        lines.append(
            f"rates: sim {rt:.0f} Hz ({rt * e.sim.control_dt:.2f}x real time), control {rt:.0f} Hz, "
            f"commands {e.command_rate.rate:.0f} Hz, IK {e.ik_time.rate:.0f} Hz "
            f"({1e3 * e.ik_seconds:.2f} ms), render {self.render_rate.rate:.0f} Hz"
        )
        warn = []
        if rec is not None:
            temp = rec.state.motor_temperature
            hot = np.argsort(temp)[::-1][:3]
            lines.append(
                "hottest motors: "
                + ", ".join(f"{UPPER_BODY_JOINTS[i].replace('_joint', '')} {temp[i]:.0f} °C" for i in hot)
            )
        if ctrl.saturated.any():
            warn.append(f"⚠️ torque saturation: {saturation_text(ctrl.saturated)}")
        stalled = None if self.drive_without_client else link.warning(self.link.stale_after)
        if stalled:
            warn.append(stalled)
        if ctrl.mode.startswith("damping"):
            warn.append(
                "⚠️ arms in damping mode"
                + (" (press Release)" if "e-stop" in ctrl.mode else " (no commands: reconnect or wait)")
            )
        if e.runner.error:
            warn.append(f"❌ simulation stopped: {e.runner.error} (reset the scene)")
        if getattr(e, "last_error", None):
            warn.append(f"⚠️ {e.last_error}")
        return "  \n".join(lines), "  \n".join(warn)


def _where(exc: BaseException) -> str:
    """Where `exc` was raised, as " (at file:line in function)" for the status line (the
    innermost frame of its traceback; "" without one)."""
    import os
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    f = frames[-1]
    return f" (at {os.path.basename(f.filename)}:{f.lineno} in {f.name})"


def serve(
    task: str = "wipe_table",
    *,
    variation: str = "seen",
    seed: int = 0,
    robot_xml: str | None = None,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    duration: float | None = None,
    stale_after: float = STALE_AFTER,
    loop_priority: int = LOOP_PRIORITY,
) -> int:
    """Run the page until Ctrl-C (or for `duration` simulated seconds)."""
    app = TeleopApp(
        task,
        variation=variation,
        seed=seed,
        robot_xml=robot_xml,
        host=host,
        port=port,
        stale_after=stale_after,
        loop_priority=loop_priority,
    )
    app.start()
    print(f"hmc teleop: {task} ({variation}, seed {seed}) at {app.url}  (Ctrl-C stops)", flush=True)
    runner, waited = app.engine.runner, time.monotonic() + 2.0
    while runner.priority_status == "not started" and time.monotonic() < waited:
        time.sleep(0.01)
    print(f"hmc teleop: the simulation loop runs at {runner.priority_status}", flush=True)
    next_report = 1.0
    last_actions: tuple[object, int] | None = None  # (policy, its action count) at the last report
    try:
        while duration is None or app.engine.sim.time < duration:
            time.sleep(0.05)
            if app.engine.runner.error and duration is not None:
                print(f"hmc teleop: {app.engine.runner.error}", flush=True)
                break
            if app.engine.sim.time < next_report - 1.0:  # the scene was reset: its clock restarted
                next_report = float(np.floor(app.engine.sim.time)) + 1.0
            if app.engine.sim.time >= next_report:
                st = app._last_task
                if st is not None:
                    stages = " ".join(f"{k}={'yes' if v else 'no'}" for k, v in st.stages.items())
                    op = app.engine.policy
                    rate = ""
                    if op is not None and last_actions is not None and last_actions[0] is op:
                        rate = f"  policy={op.actions - last_actions[1]} actions/s"  # per simulated second
                    last_actions = None if op is None else (op, op.actions)
                    print(
                        f"t={next_report:5.1f} s  success={'yes' if st.success else 'no'}  "
                        f"failure={st.failure or '-'}  {stages}{rate}",
                        flush=True,
                    )
                next_report += 1.0
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0
