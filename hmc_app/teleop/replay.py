"""`hmc replay FILE|FOLDER`: recorded episodes played back on a viser page.

The page reads the recording format only. The scene's geometry is rebuilt from the
episode's metadata (task, variation, seed: the same MJCF, checked against the recorded
``scene_sha256``) and posed, never simulated, from ``/truth/scene`` (the simulator's full
joint state at 50 Hz): the robot, its floating base and the task's objects. Beside it: a
timeline slider with play/pause and speed, the estimated (orange) and true (green) palm
forces from ``/control/palm_wrench_estimate`` and ``/truth/palm_force``, the script's phase
(``phase`` events) and the controller's mode, the blend weights, stiffness, forces and the
shoulders' and elbows' applied torques as plots that end at the cursor, the head-camera
frame, the metadata and the result; a list of the folder's episodes (outcome, length, task)
with "Keep" and "Discard", written to the folder's curation file
(`hmc_app.record.curation`), which `hmc data build` honours.

A recording made before ``/truth/scene`` existed has no poses to show: the page says so and
plays its plots, forces and camera only.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import viser
import viser.uplot

import hmc_app.record.curation as curation
from hmc_app.geometry import quaternion_wxyz_to_matrix
from hmc_app.record import Episode, read_episode
from hmc_app.record.episode_meta import RecordingError
from hmc_app.record.episode_reader import episode_files
from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS
from hmc_app.teleop import loop_safe_event
from hmc_app.teleop.address import DEFAULT_HOST, check_port_free
from hmc_app.teleop.runner import SceneSnapshot
from hmc_app.teleop.scene_view import SceneView
from hmc_app.vocabulary import EXPERTS, PALM_SITES

__all__ = ["ReplayPage", "replay_files", "SPEEDS", "PLOT_WINDOW_S", "FRAME_RATE", "SUMMARY_LIMIT"]

#: Playback speeds offered [x real time].
SPEEDS = ("0.25", "0.5", "1", "2", "4")
#: The plots show this much [s] of the episode, ending at the cursor.
PLOT_WINDOW_S = 10.0
#: Folders of up to this many files list each episode's task, seed, length and outcome when
#: the page opens; a larger folder opens with the names and fills them in from a thread.
SUMMARY_LIMIT = 200
#: Playback frames per second of wall time.
FRAME_RATE = 20.0
#: Plot points per series (the window is decimated to this).
_PLOT_POINTS = 400
_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
#: The joints whose applied torque is plotted: both shoulders' pitch and both elbows.
_TORQUE_JOINTS = ("left_shoulder_pitch_joint", "left_elbow_joint", "right_shoulder_pitch_joint", "right_elbow_joint")
_TORQUE_COLUMNS = [UPPER_BODY_JOINTS.index(j) for j in _TORQUE_JOINTS]


def replay_files(paths: list[str | Path]) -> list[Path]:
    """The episode files named by `paths` (files as given, folders expanded to their sorted
    ``*.mcap``, discarded ones included, so they can be kept again); raises `RecordingError`
    naming a missing path or an empty folder."""
    if not paths:
        raise RecordingError("no recordings given: name an MCAP file or a folder of them")
    return [p for p, _ in episode_files(paths)]


@dataclass
class _Loaded:
    """One episode ready to pose: the recording, the rebuilt scene and its arrays."""

    path: Path
    episode: Episode
    model: mujoco.MjModel | None
    data: mujoco.MjData | None
    scene_note: str
    duration: float


def _rebuild_scene(episode: Episode) -> tuple[mujoco.MjModel | None, mujoco.MjData | None, str]:
    """The recorded scene's model, or None and why not."""
    from hmc_app.record.episode_meta import scene_description_hash
    from hmc_app.sim.scene import build_scene
    from hmc_app.sim.tasks import make_task

    meta = episode.meta
    if len(episode.scene) == 0:
        return None, None, "this recording has no /truth/scene poses (made before they were recorded)"
    try:
        spec = build_scene(make_task(str(meta["task"]), variation=str(meta["variation"]), seed=int(meta["seed"])))
    except Exception as exc:
        return None, None, f"the scene cannot be rebuilt: {exc}"
    recorded = str(meta.get("scene_sha256") or "")
    if recorded and scene_description_hash(spec) != recorded:
        return None, None, "the scene rebuilt from this version differs from the recorded one (scene_sha256)"
    model = spec.compile()
    if episode.scene.qpos.shape[1] != model.nq:
        return None, None, f"recorded poses have {episode.scene.qpos.shape[1]} entries, the scene {model.nq}"
    return model, mujoco.MjData(model), ""


def _at(times: np.ndarray, t: float) -> int:
    """Index of the last sample at or before t (0 before the first)."""
    return max(0, int(np.searchsorted(times, t, side="right")) - 1)


class ReplayPage:
    """The replay page for `files` on http://host:port."""

    def __init__(
        self, files: list[Path], *, host: str = DEFAULT_HOST, port: int = 8090, summary_limit: int = SUMMARY_LIMIT
    ) -> None:
        check_port_free(host, port)
        self.files = list(files)
        loop_safe_event.install()  # before the server makes its message buffers
        self.server = viser.ViserServer(host=host, port=port, label="hmc replay", verbose=False)
        self.url = f"http://{host}:{port}"
        self._lock = threading.Lock()
        self._loaded: _Loaded | None = None
        self._view: SceneView | None = None
        self._playing = False
        self._stop = threading.Event()
        later = len(self.files) > summary_limit
        self._labels = [f"{i + 1}. {p.name}" for i, p in enumerate(self.files)]
        if not later:
            self._labels = [self._summary(i) for i in range(len(self.files))]
        self._shown = -1  # the episode loaded last
        g = self.server.gui
        with g.add_folder("Episodes"):
            self.episode_list = g.add_dropdown("Episode", self._labels)
            self.info = g.add_markdown("")
            self.keep = g.add_button("Keep")
            self.discard = g.add_button("Discard")
            self.verdict = g.add_markdown("")
        with g.add_folder("Timeline"):
            self.time_slider = g.add_slider("Time [s]", min=0.0, max=1.0, step=0.02, initial_value=0.0)
            self.play = g.add_button("Play")
            self.speed = g.add_dropdown("Speed", SPEEDS, initial_value="1")
            self.show_truth = g.add_checkbox("Show true contact force", True)
            self.now = g.add_markdown("")
        with g.add_folder("Head camera"):
            self.camera = g.add_image(np.zeros((60, 80, 3), np.uint8), label="head camera")
        with g.add_folder("Plots"):
            self.plots = self._make_plots()
        self.episode_list.on_update(lambda _: self._select())
        self.time_slider.on_update(lambda _: self.seek(self.time_slider.value))
        self.play.on_click(lambda _: self._toggle_play())
        self.keep.on_click(lambda _: self._mark(True))
        self.discard.on_click(lambda _: self._mark(False))
        self.show_truth.on_update(lambda _: self.seek(self.time_slider.value))
        self.show(0)
        self._player = threading.Thread(target=self._play_loop, name="hmc-replay-player", daemon=True)
        self._player.start()
        self.summaries_done = threading.Event()
        if later:
            threading.Thread(target=self._fill_summaries, name="hmc-replay-summaries", daemon=True).start()
        else:
            self.summaries_done.set()

    # -- episodes ------------------------------------------------------------------------
    def _label(self, i: int) -> str:
        return self._labels[i]

    def _index(self) -> int:
        """The selected episode: the number its label starts with, less one."""
        return int(str(self.episode_list.value).split(".", 1)[0]) - 1

    def _select(self) -> None:
        """The episode list's callback: load the selected episode unless it is on show."""
        if self._index() != self._shown:
            self.show(self._index())

    def _summary(self, i: int) -> str:
        """File `i`'s line: its task, seed, length and outcome, from a scan of the file."""
        from hmc_app.record import check_recording

        path = self.files[i]
        label = f"{i + 1}. {path.name}"
        try:
            r = check_recording(path)
        except RecordingError as exc:
            return label + f" · unreadable ({str(exc)[:60]})"
        if r.result is None:
            outcome = "not closed cleanly"
        else:
            outcome = "success" if r.result.get("success") == "true" else "failure"
        return label + f" · {r.meta.get('task')} seed {r.meta.get('seed')} · {r.duration:.1f} s · {outcome}"

    def _fill_summaries(self, batch: int = 50) -> None:
        """A large folder's lines, `batch` files at a time, into the episode list. The
        selected episode stays selected (and is not reloaded): the list first holds the new
        lines and the old selected one, the selection moves to its new line, then the old
        line goes."""
        for start in range(0, len(self.files), batch):
            if self._stop.is_set():
                return
            for i in range(start, min(start + batch, len(self.files))):
                self._labels[i] = self._summary(i)
            selected = str(self.episode_list.value)
            new = tuple(self._labels)
            self.episode_list.options = (*new, selected) if selected not in new else new
            self.episode_list.value = new[self._index()]
            self.episode_list.options = new
        self.summaries_done.set()

    def show(self, index: int) -> None:
        """Load episode `index` and put the cursor at its start."""
        path = self.files[index]
        self._shown = index
        with self._lock:
            try:
                episode = read_episode(path, recover=True)
            except RecordingError as exc:
                self.info.content = f"**{path.name}**: cannot be read: {exc}"
                return
            model, data, note = _rebuild_scene(episode)
            duration = float(episode.time[-1]) if len(episode.time) else 0.0
            self._loaded = _Loaded(path, episode, model, data, note, duration)
            if self._view is not None:
                self._view.remove()
                self._view = None
            if model is not None and data is not None:
                self._pose(0)
                self._view = SceneView(self.server, model, self._snapshot(), deadband=0.0)  # exact poses
        self._playing = False
        self.play.label = "Play"
        self.time_slider.max = max(duration, 0.02)
        self.info.content = self._describe()
        self.verdict.content = self._verdict_text()
        self.time_slider.value = 0.0
        self.seek(0.0)

    def _describe(self) -> str:
        ld = self._loaded
        assert ld is not None
        m, r = ld.episode.meta, ld.episode.result
        outcome = "not closed cleanly" if r is None else ("success" if r.get("success") else "failure")
        lines = [
            f"**{ld.path.name}**: {m.get('task')} ({m.get('variation')}, seed {m.get('seed')}), "
            f"{ld.duration:.1f} s, {outcome}",
            f"source {m.get('source')}, operator {m.get('operator') or '-'}, solve {m.get('palm_wrench_solve', '-')}, "
            f"observer {m.get('observer_gain', '-')} 1/s",
        ]
        if ld.scene_note:
            lines.append(f"*{ld.scene_note}*")
        return "\n\n".join(lines)

    def _verdict_text(self) -> str:
        ld = self._loaded
        assert ld is not None
        state = curation.verdict(ld.path)
        return {None: "not marked", True: "kept", False: "**discarded** (hmc data build leaves it out)"}[state]

    def _mark(self, keep: bool) -> None:
        ld = self._loaded
        if ld is None:
            return
        curation.mark(ld.path, keep)
        self.verdict.content = self._verdict_text()

    # -- the cursor ------------------------------------------------------------------------
    def _pose(self, i: int) -> None:
        ld = self._loaded
        assert ld is not None and ld.model is not None and ld.data is not None
        ld.data.qpos[:] = ld.episode.scene.qpos[i]
        mujoco.mj_kinematics(ld.model, ld.data)

    def _snapshot(self) -> SceneSnapshot:
        ld = self._loaded
        assert ld is not None and ld.model is not None and ld.data is not None
        d, m = ld.data, ld.model
        sites = [m.site(s).id for s in PALM_SITES]
        pelvis = m.body("pelvis").id
        return SceneSnapshot(
            0,
            float(d.time),
            d.xpos.copy(),
            d.xquat.copy(),
            d.site_xpos[sites].copy(),
            d.site_xmat[sites].reshape(2, 3, 3).copy(),
            d.xpos[pelvis].copy(),
            d.xmat[pelvis].reshape(3, 3).copy(),
            d.qpos.copy(),
            d.mocap_pos.copy(),
            d.mocap_quat.copy(),
        )

    def seek(self, t: float) -> None:
        """Show the episode at robot time t [s]."""
        with self._lock:
            ld = self._loaded
            if ld is None:
                return
            ep = ld.episode
            k = _at(ep.time, t)
            if self._view is not None:
                self._pose(_at(ep.scene.time, t))
                snap = self._snapshot()
                self._view.update(snap)
                rot = quaternion_wxyz_to_matrix(ep.state.imu_quat[k])
                estimate = np.stack([rot @ ep.wrench_estimate.left[k, :3], rot @ ep.wrench_estimate.right[k, :3]])
                truth = np.stack([ep.force_truth.left[k], ep.force_truth.right[k]])
                self._view.show_truth = bool(self.show_truth.value)
                self._view.update_forces(snap, estimate, truth)
            self.now.content = self._now_text(k, t)
            if len(ep.images):
                j = _at(ep.images.times, t)
                self.camera.image = ep.images[j]
            self._update_plots(t)

    def _now_text(self, k: int, t: float) -> str:
        ep = self._loaded.episode if self._loaded is not None else None
        if ep is None or not len(ep.time):
            return ""
        phase = "-"
        for e in ep.events:
            if e.kind == "phase" and e.time <= t:
                phase = f"**{e.data.get('phase', '-')}**"
            elif e.kind == "gave_up" and e.time <= t:
                phase += " (the script gave up)"
        weights = ", ".join(f"{name} {w:.2f}" for name, w in zip(EXPERTS, ep.status.weights[k]))
        return f"t = {ep.time[k]:.2f} s · phase {phase} · mode {ep.status.mode[k]}\n\nweights: {weights}"

    # -- plots ------------------------------------------------------------------------------
    def _make_plots(self) -> dict[str, viser.GuiUplotHandle]:
        g = self.server.gui
        zeros = (np.zeros(2), np.zeros(2))

        def chart(title: str, labels: tuple[str, ...]) -> viser.GuiUplotHandle:
            series = [viser.uplot.Series(label="t [s]")]
            series += [viser.uplot.Series(label=lab, stroke=_COLORS[i % 4], width=2) for i, lab in enumerate(labels)]
            return g.add_uplot(
                data=(zeros[0], *[zeros[1]] * len(labels)),
                series=tuple(series),
                title=title,
                aspect=2.0,
                scales={"x": viser.uplot.Scale(time=False, auto=True)},
            )

        return {
            "weights": chart("blend weights", tuple(EXPERTS)),
            "forces": chart("palm force [N] (estimate, truth)", ("left est", "right est", "left true", "right true")),
            "stiffness": chart("Cartesian stiffness x [N/m]", ("left", "right")),
            "torque": chart("applied torque [N m]", tuple(j.replace("_joint", "") for j in _TORQUE_JOINTS)),
        }

    def _update_plots(self, t: float) -> None:
        ep = self._loaded.episode if self._loaded is not None else None
        if ep is None or len(ep.time) < 2:
            return
        lo, hi = np.searchsorted(ep.time, [t - PLOT_WINDOW_S, t], side="right")
        hi = max(hi, lo + 2)
        idx = np.unique(np.linspace(lo, min(hi, len(ep.time)) - 1, _PLOT_POINTS).astype(int))
        x = ep.time[idx]
        self.plots["weights"].data = (x, *[ep.status.weights[idx, i] for i in range(len(EXPERTS))])
        est = [np.linalg.norm(ep.wrench_estimate[side][idx, :3], axis=1) for side in ("left", "right")]
        true = [np.linalg.norm(ep.force_truth[side][idx], axis=1) for side in ("left", "right")]
        self.plots["forces"].data = (x, *est, *true)
        tau = np.asarray(ep.state.tau)
        self.plots["torque"].data = (x, *[tau[idx, i] for i in _TORQUE_COLUMNS])
        stiffness = self._stiffness_at(x)
        if stiffness is not None:
            self.plots["stiffness"].data = (x, stiffness[:, 0], stiffness[:, 1])

    def _stiffness_at(self, x: np.ndarray) -> np.ndarray | None:
        """(len(x), 2) the commanded Cartesian x stiffness per hand in force at times x."""
        ep = self._loaded.episode if self._loaded is not None else None
        if ep is None or not len(ep.profiles):
            return None
        key = "cartesian_impedance.stiffness"
        if key not in ep.profiles.keys():
            return None
        values = np.asarray(ep.profiles[key]).reshape(len(ep.profiles), 2, -1)[:, :, 0]
        i = np.clip(np.searchsorted(ep.profiles.time, x, side="right") - 1, 0, len(values) - 1)
        return values[i]

    # -- playback -----------------------------------------------------------------------------
    def _toggle_play(self) -> None:
        self._playing = not self._playing
        self.play.label = "Pause" if self._playing else "Play"

    def _play_loop(self) -> None:
        period = 1.0 / FRAME_RATE
        while not self._stop.is_set():
            start = time.monotonic()
            if self._playing and self._loaded is not None:
                t = float(self.time_slider.value) + float(self.speed.value) * period
                if t >= self._loaded.duration:
                    t = self._loaded.duration
                    self._playing = False
                    self.play.label = "Play"
                self.time_slider.value = round(t, 2)  # its on_update seeks
            self._stop.wait(max(0.0, period - (time.monotonic() - start)))

    def stop(self) -> None:
        self._stop.set()
        self._player.join(timeout=2.0)
        self.server.stop()
