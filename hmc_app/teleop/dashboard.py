"""The second operator's dashboard: modes and blend, gains, force, whole body, safety,
scene selection, recording and policy, plus the status panel.

All widgets live in viser's shared GUI, so every tab shows the same values and any tab may
change them (the last change wins). Callbacks run on viser's worker threads and only call
the thread-safe `OperatorState` setters, `MetaController.estop/release` (flags read by
the loop) or `TeleopEngine.rebuild`. Every input from a tab also makes that tab the
controlling one (`TeleopApp.note_input`, see `hmc_app.teleop.heartbeat`).

The per-expert weight sliders and the waist sliders follow the operator state (`follow`,
10 Hz from the render loop; the waist at once when the head gizmo moves): they show the
blend weights while a mode transition moves them (in direct mode they are the operator's
input and are left alone) and the waist the head gizmo set. Values the server sets this
way run the widgets' callbacks too (viser calls them on assignment) but with no client;
the callbacks ignore such events, so following never feeds back as operator input. A
slider a tab moved in the last `FOLLOW_HOLD` seconds is not overwritten.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import viser

from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.sim.whole_body import BASE_HEIGHT_RANGE
from hmc_app.teleop.collection import EpisodeCollection
from hmc_app.teleop.input_guard import checked_input
from hmc_app.teleop.operator_state import FORCE_AXES
from hmc_app.teleop.recording import RecordingControl, sanitize_episode_name
from hmc_app.vocabulary import EXPERT_KINDS, EXPERTS, HANDS, TASK_NAMES, VARIATIONS

__all__ = ["Dashboard", "MODE_LABELS", "TASKS", "FOLLOW_HOLD"]

#: Seconds after a tab moved a slider during which `Dashboard.follow` leaves it alone.
FOLLOW_HOLD = 0.5
#: The Policy tab's temporal-ensembling coefficient (ACT's m, as `hmc rollout --ensemble 0.01`).
ENSEMBLE_COEFFICIENT = 0.01

MODE_LABELS = {
    "position": "Position",
    "joint_impedance": "Joint impedance",
    "cartesian_impedance": "Cartesian impedance",
    "hybrid": "Hybrid force-position",
}
TASKS = TASK_NAMES


class Dashboard:
    """Builds the GUI on `server` for `app` (a `TeleopApp`)."""

    def __init__(self, server: viser.ViserServer, app) -> None:
        self.server = server
        self.app = app
        self._touched: dict[int, float] = {}  # id(widget) -> when a tab last moved it
        self._good: dict[int, object] = {}  # id(widget) -> its last accepted value (`_accept`)
        self._rec_shown: Path | None = None  # the recording the Record tab's line last showed
        engine = app.engine
        op = engine.operator
        gui = server.gui
        self.status = gui.add_markdown("starting...")
        self.warning = gui.add_markdown("")
        with gui.add_folder("Safety"):
            self.estop = gui.add_button("E-STOP (damping)", color="red")
            self.release = gui.add_button("Release e-stop", color="green")
            self.snap = gui.add_button("Snap gizmos to hands")
        self._on_click(self.estop, lambda: app.engine.session.controller.estop())
        self._on_click(self.release, self._release)
        self._on_click(self.snap, app.snap_gizmos)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Mode"):
            self.mode_buttons = {}
            for name in EXPERTS:
                b = gui.add_button(MODE_LABELS[name])
                self._on_click(b, lambda name=name: self._set_mode(name))
                self.mode_buttons[name] = b
            self.transition = gui.add_slider("Transition [s]", 0.0, 5.0, 0.1, op.transition_time)
            self._on_update(self.transition, lambda: app.engine.operator.set_transition_time(self.transition.value))
            self.direct = gui.add_checkbox("Direct weights", False)
            self.weight_sliders = [
                gui.add_slider(f"g {MODE_LABELS[n]}", 0.0, 1.0, 0.01, float(op.weights[i]))
                for i, n in enumerate(EXPERTS)
            ]
            for s in self.weight_sliders:
                self._on_update(s, self._direct_weights)
            self._on_update(self.direct, self._direct_weights)
            self.mode_text = gui.add_markdown("")
        with tabs.add_tab("Gains"):
            self.gain_sliders = {}
            for h, side in enumerate(HANDS):
                with gui.add_folder(f"{side.capitalize()} hand"):
                    ks = gui.add_slider(
                        f"{side} Cartesian stiffness [N/m]", 0.0, 2000.0, 10.0, float(op.cartesian_stiffness[h])
                    )
                    kd = gui.add_slider(
                        f"{side} Cartesian damping [N s/m]", 0.0, 150.0, 1.0, float(op.cartesian_damping[h])
                    )
                    js = gui.add_slider(
                        f"{side} joint stiffness [x default]", 0.0, 4.0, 0.05, float(op.joint_stiffness_scale[h])
                    )
                    jd = gui.add_slider(
                        f"{side} joint damping [x default]", 0.0, 4.0, 0.05, float(op.joint_damping_scale[h])
                    )
                    self._on_update(ks, lambda h=h, s=ks: app.engine.operator.set_cartesian_gains(h, stiffness=s.value))
                    self._on_update(kd, lambda h=h, s=kd: app.engine.operator.set_cartesian_gains(h, damping=s.value))
                    self._on_update(
                        js, lambda h=h, s=js: app.engine.operator.set_joint_gains(h, stiffness_scale=s.value)
                    )
                    self._on_update(jd, lambda h=h, s=jd: app.engine.operator.set_joint_gains(h, damping_scale=s.value))
                    self.gain_sliders[side] = (ks, kd, js, jd)
        with tabs.add_tab("Force"):
            gui.add_markdown(
                "Hybrid force-position: force set-point along a pelvis-frame axis, per hand "
                "(0 N: the hybrid expert holds position on every axis)."
            )
            self.force_widgets = {}
            for h, side in enumerate(HANDS):
                f = gui.add_slider(f"{side} force [N]", 0.0, 40.0, 0.5, float(op.force[h]))
                a = gui.add_dropdown(f"{side} force axis", tuple(FORCE_AXES), initial_value=op.force_axis[h])
                self._on_update(f, lambda h=h, s=f: app.engine.operator.set_force(h, force=s.value))
                self._on_update(a, lambda h=h, s=a: app.engine.operator.set_force(h, axis=s.value))
                self.force_widgets[side] = (f, a)
        with tabs.add_tab("Body"):
            lo, hi = BASE_HEIGHT_RANGE
            self.height = gui.add_slider("Base height [m]", lo, hi, 0.01, float(op.base_height))
            self.vx = gui.add_slider("Base vx [m/s]", -0.5, 0.5, 0.01, 0.0)
            self.vy = gui.add_slider("Base vy [m/s]", -0.5, 0.5, 0.01, 0.0)
            self.wz = gui.add_slider("Base yaw rate [rad/s]", -1.0, 1.0, 0.01, 0.0)
            self.stop_base = gui.add_button("Stop base")
            self.waist = [
                gui.add_slider(f"Waist {n} [rad]", -lim, lim, 0.01, float(op.waist_rpy[i]))
                for i, (n, lim) in enumerate((("roll", 0.52), ("pitch", 0.52), ("yaw", 2.6)))
            ]
            for s in (self.height, self.vx, self.vy, self.wz):
                self._on_update(s, self._whole_body)
            for i, s in enumerate(self.waist):
                self._on_update(s, lambda i=i: self._waist(i))
            self._on_click(self.stop_base, self._stop_base)
            gui.add_markdown("The head gizmo steers the waist too.")
        with tabs.add_tab("Scene"):
            self.task = gui.add_dropdown(
                "Task", TASKS, initial_value=engine.task_name if engine.task_name in TASKS else TASKS[0]
            )
            self.variation = gui.add_dropdown("Variation", VARIATIONS, initial_value=engine.variation)
            self.seed = gui.add_number("Seed", engine.seed, min=0, max=10**6, step=1)
            self._guard(self.task, self.variation, self.seed)
            self.reset = gui.add_button("Reset scene")
            self._on_click(
                self.reset, lambda: app.reset_scene(self.task.value, self.variation.value, int(self.seed.value))
            )
            self.show_truth = gui.add_checkbox("Show true contact force (simulator)", False)
            self._on_update(self.show_truth, lambda: app.set_show_truth(self.show_truth.value))
        with tabs.add_tab("Record"):
            self._build_collection(gui, app.collection, app.recording.available)
            self._build_recording(gui, app.recording)
        with tabs.add_tab("Script"):
            self.script_kind = gui.add_dropdown(
                "Expert kind",
                EXPERT_KINDS,
                initial_value="multi",
                hint="multi: the phase table's experts, switched on sensed events; position or "
                "compliant: one expert throughout (hmc demos --experts)",
            )
            self.script_fresh = gui.add_checkbox(
                "Start from the scene's initial state", True, hint="reset the scene first, as hmc demos does"
            )
            self.script_run = gui.add_button("Run scripted expert")
            self.script_stop = gui.add_button("Stop script (back to the gizmos)", disabled=True)
            self.script_status = gui.add_markdown(
                "The task's scripted expert drives the robot; the status line shows its phase."
            )
            self._on_click(self.script_run, self._run_script)
            self._on_click(self.script_stop, self._stop_script)
        with tabs.add_tab("Policy"):
            models = _checkpoints()
            self.policy = gui.add_dropdown("Checkpoint", tuple(models) or ("(none in models/)",), disabled=not models)
            self._guard(self.policy, self.script_kind)
            self.policy_fresh = gui.add_checkbox(
                "Start from the scene's initial state",
                True,
                disabled=not models,
                hint="reset the scene (same task, variation and seed) first, as "
                "hmc rollout does; off: take over from where the robot is",
            )
            self.policy_ensemble = gui.add_checkbox(
                "Temporal ensembling (ACT, m = 0.01)",
                False,
                disabled=not models,
                hint="predict a chunk at every action and average what every "
                "chunk predicted for it (hmc rollout --ensemble 0.01); "
                "off: play each chunk whole",
            )
            self.policy_run = gui.add_button("Run policy", disabled=not models)
            self.policy_stop = gui.add_button("Stop policy (back to the gizmos)", disabled=True)
            self.policy_take = gui.add_button(
                "Take over", disabled=True, hint="drive with the gizmos from where the robot is (or grab a gizmo)"
            )
            self.policy_back = gui.add_button(
                "Hand back", disabled=True, hint="the policy drives again from the current observation"
            )
            self.policy_status = gui.add_markdown(
                "A policy drives the robot; the plots show its router weights and predicted stiffness."
                if models
                else "No checkpoint in models/: train one with `hmc train`."
            )
            self._on_click(self.policy_run, self._run_policy)
            self._on_click(self.policy_stop, self._stop_policy)
            self._on_click(self.policy_take, lambda: self.app.engine.take_over("take over button"))
            self._on_click(self.policy_back, self.app.engine.hand_back)
        with gui.add_folder("Plots (last 10 s)"):
            from hmc_app.teleop.plots import Plots

            self.plots = Plots(server)

    # -- wiring ------------------------------------------------------------------------------
    def _from_tab(self, event) -> bool:
        """True for an event a tab sent (and that tab takes control); False for one the
        server caused by assigning a value itself (viser runs on_update callbacks then too,
        with no client)."""
        client_id = getattr(event, "client_id", None)
        if client_id is None:
            return False
        self._touched[id(getattr(event, "target", None))] = time.monotonic()
        self.app.note_input(client_id)
        return True

    def _on_update(self, handle, action) -> None:
        """`action()` when a tab changes `handle` (never for values the server sets), with
        the value first checked (`_accept`)."""
        self._good[id(handle)] = handle.value

        def run(event) -> None:
            if self._from_tab(event) and self._accept(handle):
                action()

        handle.on_update(run)

    def _guard(self, *handles) -> None:
        """Check what a tab sends to inputs that are read later (by a button)."""
        for handle in handles:
            self._good[id(handle)] = handle.value
            handle.on_update(lambda event, h=handle: self._accept(h) if self._from_tab(event) else None)

    def _accept(self, handle) -> bool:
        """Whether `handle`'s new value may be acted on: a value out of the widget's range is
        clamped into it, one that is no value for it (not finite, not a number, not an
        option) is replaced by the last good one (`checked_input`); either way the widget
        shows what is kept. False when refused."""
        value = handle.value
        kept, verdict = checked_input(
            value,
            self._good.get(id(handle), value),
            lo=getattr(handle, "min", None),
            hi=getattr(handle, "max", None),
            options=getattr(handle, "options", None),
        )
        if verdict != "ok":
            handle.value = kept  # server-set: its callbacks see no client and do nothing
            label = getattr(handle, "label", "input")
            self.app.engine.last_error = f"{label}: {verdict} {str(value)[:40]!r} (kept {kept!r})"
        self._good[id(handle)] = kept
        return verdict != "refused"

    def _on_click(self, handle, action) -> None:
        handle.on_click(lambda event: action() if self._from_tab(event) else None)

    # -- following the operator state ----------------------------------------------------------
    def _show(self, slider, value: float) -> None:
        if time.monotonic() - self._touched.get(id(slider), -np.inf) < FOLLOW_HOLD:
            return  # a tab is moving it: do not fight the operator's hand
        v = round(float(value), 2)
        if slider.value != v:
            slider.value = v  # runs the slider's callback with no client: ignored

    def follow(self) -> None:
        """Weight sliders to the blend weights (unless in direct mode, where they are the
        input) and waist sliders to the waist command."""
        op = self.app.engine.operator
        if not op.direct:
            for s, w in zip(self.weight_sliders, op.weights):
                self._show(s, w)
        self.sync_waist()

    # -- policy ------------------------------------------------------------------------------
    def _run_policy(self) -> None:
        name = self.policy.value
        if self.policy_fresh.value:  # the episode clock and the task's time limit start with the policy
            engine = self.app.engine
            self.app.reset_scene(engine.task_name, engine.variation, engine.seed)
        try:
            text = self.app.engine.start_policy(
                str(Path("models") / name),
                ensemble=ENSEMBLE_COEFFICIENT if self.policy_ensemble.value else None,
                recording=self.app.recording.recording,
            )
        except Exception as exc:  # a broken checkpoint: say so on the page, keep teleoperating
            self.policy_status.content = f"Could not load {name}: {exc}"
            return
        self.policy_status.content = f"Policy running: {text}"
        self.policy_stop.disabled = False
        self.policy_run.disabled = True

    def _stop_policy(self) -> None:
        self.app.engine.stop_policy()
        self.app.snap_gizmos()
        self.policy_status.content = "Policy stopped: the gizmos drive the robot again."
        self.policy_stop.disabled = True
        self.policy_run.disabled = False

    def sync_policy_buttons(self) -> None:
        """Take over / Hand back enabled as the policy drives or waits (`TeleopEngine.on_control`)."""
        e = self.app.engine
        if not hasattr(self, "policy_take"):
            return
        self.policy_take.disabled = e.policy is None
        self.policy_back.disabled = e.held_policy is None
        if e.held_policy is not None:
            self.policy_status.content = "The operator has taken over: Hand back lets the policy drive again."
        elif e.policy is not None and "Policy running" not in self.policy_status.content:
            self.policy_status.content = "Policy running again (handed back)."

    # -- script ------------------------------------------------------------------------------
    def _run_script(self) -> None:
        engine = self.app.engine
        if self.script_fresh.value:
            self.app.reset_scene(engine.task_name, engine.variation, engine.seed)
        self._stop_policy()
        text = self.app.engine.start_script(self.script_kind.value)
        self.script_status.content = f"Script running: {text}"
        self.script_stop.disabled = False
        self.script_run.disabled = True

    def _stop_script(self) -> None:
        self.app.engine.stop_script()
        self.app.snap_gizmos()
        self.script_status.content = "Script stopped: the gizmos drive the robot again."
        self.script_stop.disabled = True
        self.script_run.disabled = False

    # -- dataset collection ------------------------------------------------------------------
    def _build_collection(self, gui, col: EpisodeCollection, available: bool) -> None:
        with gui.add_folder("Dataset collection"):
            self.col_name = gui.add_text("Dataset name", "demos")
            self.col_record = gui.add_button("Record episode", disabled=not available, color="red")
            self.col_next = gui.add_button("Save and next", disabled=not available, color="green")
            self.col_again = gui.add_checkbox("Record the next one too", True)
            self.col_discard = gui.add_button("Discard and reset", disabled=not available)
            self.col_text = gui.add_markdown(col.summary())
        if not available:
            return
        self._on_click(self.col_record, lambda: self._col(col, lambda: self._col_record(col)))
        self._on_click(
            self.col_next, lambda: self._col(col, lambda: col.save_and_next(record_next=bool(self.col_again.value)))
        )
        self._on_click(self.col_discard, lambda: self._col(col, col.discard))

    def _col_record(self, col: EpisodeCollection) -> None:
        if col.name != sanitize_episode_name(self.col_name.value):
            col.open(self.col_name.value)
        if not col.recording_episode:
            col.start()

    def _col(self, col: EpisodeCollection, action) -> None:
        try:
            action()
            self.col_text.content = col.summary()
        except Exception as exc:  # shown to the operator, the app keeps running
            self.col_text.content = f"Collection error: {exc}"
        self.seed.value = int(self.app.engine.seed)  # the scene a reset moved to

    # -- recording ---------------------------------------------------------------------------
    def _build_recording(self, gui, rc: RecordingControl) -> None:
        self.rec_name = gui.add_text("Episode name", "episode")
        disabled = not rc.available
        self.rec_start = gui.add_button("Start recording", disabled=disabled, color="red")
        self.rec_stop = gui.add_button("Stop and save", disabled=disabled)
        self.rec_discard = gui.add_button("Discard", disabled=disabled)
        self.rec_success = gui.add_button("Mark success", disabled=disabled, color="green")
        self.rec_failure = gui.add_button("Mark failure", disabled=disabled, color="orange")
        self.rec_download = gui.add_button("Download last recording", disabled=disabled)
        self.rec_text = gui.add_markdown(
            "Recording is unavailable: the recorder (hmc_app.record) is not installed."
            if disabled
            else _not_recording(rc)
        )
        if disabled:
            return
        self._on_click(
            self.rec_start,
            lambda: self._rec(lambda: f"Recording to `{_recording_name(rc, rc.start(self.rec_name.value))}`"),
        )
        self._on_click(
            self.rec_stop, lambda: self._rec(lambda: f"Saved `{p.name}`" if (p := rc.stop()) else "Not recording.")
        )
        self._on_click(self.rec_discard, lambda: self._rec(lambda: (rc.discard(), "Discarded.")[1]))
        self._on_click(self.rec_success, lambda: self._rec(lambda: (rc.mark(True), "Marked: success.")[1]))
        self._on_click(self.rec_failure, lambda: self._rec(lambda: (rc.mark(False), "Marked: failure.")[1]))
        self.rec_download.on_click(lambda event: self._download(event, rc))

    def _rec(self, action) -> None:
        try:
            self.rec_text.content = action()
        except Exception as exc:  # shown to the operator, the app keeps running
            self.rec_text.content = f"Recording error: {exc}"
        self._rec_shown = self.app.recording.path

    def _download(self, event, rc: RecordingControl) -> None:
        path = rc.last_path
        if path is None or not path.is_file():
            self.rec_text.content = "No saved recording yet."
            return
        target = event.client if event.client is not None else self.server
        target.send_file_download(path.name, path.read_bytes())

    # -- callbacks ---------------------------------------------------------------------------
    def _set_mode(self, name: str) -> None:
        self.direct.value = False
        self.app.engine.operator.set_mode(name)

    def _direct_weights(self) -> None:
        if not self.direct.value:
            return
        w = np.array([s.value for s in self.weight_sliders], dtype=float)
        if w.sum() > 0:
            self.app.engine.operator.set_direct_weights(w)

    def _whole_body(self) -> None:
        self.app.engine.operator.set_whole_body(
            base_height=self.height.value, vx=self.vx.value, vy=self.vy.value, yaw_rate=self.wz.value
        )

    def _stop_base(self) -> None:
        for s in (self.vx, self.vy, self.wz):
            s.value = 0.0
        self._whole_body()

    def _waist(self, axis: int) -> None:
        """A tab moved waist slider `axis` (roll, pitch, yaw): that angle changes, the other
        two stay as commanded."""
        op = self.app.engine.operator
        rpy = np.array(op.waist_rpy, dtype=float)
        rpy[axis] = self.waist[axis].value
        op.set_whole_body(waist_rpy=rpy)
        if self.app.gizmos is not None:
            self.app.gizmos.place_head()

    def sync_waist(self) -> None:
        """Waist sliders to the operator state (after the head gizmo moved, or a snap)."""
        for s, v in zip(self.waist, self.app.engine.operator.waist_rpy):
            self._show(s, v)

    def _release(self) -> None:
        self.app.snap_gizmos()  # resume from where the arms drifted in damping: no jump
        self.app.engine.session.controller.release()

    # -- status --------------------------------------------------------------------------------
    def update_status(self, text: str, warning: str) -> None:
        if self.status.content != text:
            self.status.content = text
        if self.warning.content != warning:
            self.warning.content = warning
        op = self.app.engine.operator
        w = op.weights
        mode_text = (
            ("direct weights" if op.direct else f"mode **{MODE_LABELS[op.mode]}**")
            + " | g = "
            + ", ".join(f"{x:.2f}" for x in w)
        )
        if self.mode_text.content != mode_text:
            self.mode_text.content = mode_text
        rc = self.app.recording
        failure = rc.failure
        if failure is not None:
            text = f"Recording stopped by itself, the simulation runs on: {failure}"
            if self.rec_text.content != text:
                self.rec_text.content = text
        elif rc.path != self._rec_shown:  # a recording began or ended elsewhere (the dataset collection)
            if rc.path is not None:
                self.rec_text.content = f"Recording to `{_recording_name(rc, rc.path)}`"
            elif self.rec_text.content.startswith("Recording to"):
                self.rec_text.content = _not_recording(rc)
        self._rec_shown = rc.path


def _recording_name(rc: RecordingControl, path: Path) -> str:
    """A recording's path as the operator knows it: relative to the recordings folder."""
    try:
        return str(path.relative_to(rc.folder))
    except ValueError:
        return path.name


def _not_recording(rc: RecordingControl) -> str:
    return f"Not recording. Files go to {rc.folder.name}/."


def saturation_text(saturated: np.ndarray) -> str:
    names = [UPPER_BODY_JOINTS[i].replace("_joint", "") for i in np.flatnonzero(saturated)]
    return ", ".join(names)


def _checkpoints() -> list[str]:
    """Checkpoint directories under models/ (each holds a config.json)."""
    root = Path("models")
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / "config.json").is_file())
