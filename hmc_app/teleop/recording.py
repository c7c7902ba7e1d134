"""Recording controls: start, stop, discard, episode name, success/failure, download.

Recordings land in `recordings/` (MCAP, through `hmc_app.record.EpisodeRecorder`). The name
typed in the page is sanitised to `[A-Za-z0-9_-]` (at most 64 characters) and the path is
checked to stay inside the recordings folder, so no name can write elsewhere. When
`hmc_app.record` is not importable, the buttons are disabled and say so.
"""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

__all__ = [
    "RecordingControl",
    "sanitize_episode_name",
    "recorder_available",
    "RECORD_CAMERA_EVERY",
    "CAMERA_OWNER",
    "FRAME_GRACE",
]

_SAFE = re.compile(r"[^A-Za-z0-9_-]+")


#: Control ticks between head-camera images while recording (25 Hz, the policy rate).
RECORD_CAMERA_EVERY = 20
#: Longest wait [s] for the camera process's last frames when a recording stops.
FRAME_GRACE = 1.0
#: The owner name of the recording's head-camera request (`ControlSession.request_camera`).
CAMERA_OWNER = "recording"


def sanitize_episode_name(name: str) -> str:
    """A file stem made of letters, digits, '_' and '-' only (never empty, at most 64 chars)."""
    stem = _SAFE.sub("_", str(name)).strip("_-")[:64]
    return stem or time.strftime("episode_%Y%m%d_%H%M%S")


def recorder_available() -> bool:
    try:
        from hmc_app.record import EpisodeRecorder  # noqa: F401
    except ImportError:
        return False
    return True


class RecordingControl:
    """Wraps one `EpisodeRecorder` at a time for the engine's session."""

    def __init__(self, engine, folder: str | Path = "recordings") -> None:
        self.engine = engine
        self.folder = Path(folder).resolve()
        self.available = recorder_available()
        self.recorder = None
        self.path: Path | None = None
        self.last_path: Path | None = None
        self.outcome: bool | None = None
        #: The last saved episode's result: success, its source ("operator" when marked,
        #: else "checker") and the task's stages.
        self.last_result: dict | None = None
        #: Why the last recording stopped by itself (its writer failed: a full disk, the
        #: writer process gone), or None. The simulation runs on; the file keeps what was
        #: written (`hmc record check` reads its complete chunks).
        self.failure: str | None = None
        self._stop_requested = False  # a stop waits for the recording's last tick and frames
        self._stopped_at: float | None = None  # robot time of the recording's last tick, once stopping
        self._frames_in = threading.Event()  # set by the loop once a stopping recording has them

    def path_for(self, name: str, folder: str | None = None) -> Path:
        """Where episode `name` goes: the recordings folder, or its sub-folder `folder`
        (a dataset being collected); both names are sanitised and the path checked."""
        base = self.folder if folder is None else (self.folder / sanitize_episode_name(folder)).resolve()
        path = (base / f"{sanitize_episode_name(name)}.mcap").resolve()
        if path.parent != base or base.parent not in (self.folder, self.folder.parent):
            raise ValueError("episode path escapes the recordings folder")
        return path

    @property
    def recording(self) -> bool:
        return self.recorder is not None

    def start(self, name: str, *, folder: str | None = None) -> Path:
        """Record episode `name` (into the sub-folder `folder`, see `path_for`); a recording
        already running is saved first."""
        if not self.available:
            raise RuntimeError("recording is unavailable: hmc_app.record is not installed yet")
        if self.recorder is not None:
            self.stop()
        from hmc_app.record import EpisodeMeta, EpisodeRecorder

        path = self.path_for(name, folder)
        path.parent.mkdir(parents=True, exist_ok=True)
        session = self.engine.session
        # Head-camera images go into the recording at the policy rate, whoever else wants
        # images too (policy mode); the metadata carries the scene and robot hashes.
        session.request_camera(CAMERA_OWNER, RECORD_CAMERA_EVERY)
        self._stop_requested, self._stopped_at = False, None
        self.recorder = EpisodeRecorder(path, meta=EpisodeMeta.from_session(session, source="teleop"))
        session.listeners.append(self._on_tick)
        self.failure = None
        self.path = path
        self.outcome = None
        # The state at the start: who drives, and a running script's phase.
        self.control_event(self.engine.control_owner, "recording started")
        phase = self.engine.phase
        if phase is not None:
            self.phase_event(phase[0])
        return path

    def mark(self, success: bool) -> None:
        self.outcome = bool(success)
        if self.recorder is not None:
            self.recorder.event("operator_outcome", success=bool(success))

    def control_event(self, owner: str, cause: str) -> None:
        """Who drives from now on ("policy", "script", "operator") as a ``control`` event:
        with the one written at the start, the recording says who was in control at every
        tick, and each takeover and hand-back is an event of its own."""
        rec = self.recorder
        if rec is not None:
            rec.event("control", owner=str(owner), cause=str(cause))

    def phase_event(self, change) -> None:
        """A script's phase change (`PhaseChange`) as a ``phase`` event, as `hmc demos` records it."""
        rec = self.recorder
        if rec is not None:
            rec.event("phase", phase=change.phase, expert=change.expert, cause=change.cause)

    def give_up_event(self, phase: str | None, why: str) -> None:
        """The script's operator gave up (`ScriptedExpert.gave_up`) as a ``gave_up`` event, as
        `hmc demos` records it."""
        rec = self.recorder
        if rec is not None:
            rec.event("gave_up", phase=phase, why=str(why))

    def _on_tick(self, record) -> None:
        """The session's listener: one tick into the recorder. A recorder that fails (its
        writer gone, a full disk) stops the recording, not the simulation: the loop thread
        must never die of a log. When `stop` asks for the camera's last frames, the first
        tick this listener then hears is the recording's last, recorded whole; the
        recording's camera request is withdrawn right after it (on this thread, so no
        later tick's read can make a frame for it), and of the ticks after it only the
        frames of ticks up to it are taken, until none is still rendering."""
        from hmc_app.record import RecordingError

        rec = self.recorder
        if rec is None:
            return
        try:
            stopped = self._stopped_at
            if stopped is None and self._stop_requested:
                rec.on_tick(record)
                self._stopped_at = record.state.time
                self.engine.session.release_camera(CAMERA_OWNER)
                self._note_frames_in()
                return
            if stopped is not None:
                st = record.state
                if st.rgb is not None and st.rgb_time is not None and st.rgb_time <= stopped:
                    rec.add_image(st.rgb_time, st.rgb)
                self._note_frames_in()
                return
            rec.on_tick(record)
        except RecordingError as exc:
            self.failure = str(exc)
            self._frames_in.set()  # a stop waiting for frames has nothing left to wait for
            self._detach()
            self.last_path, self.path = self.path, None
            # The writer ends off the loop thread (it may take a moment); the file keeps its
            # complete chunks and reads back as not closed cleanly.
            threading.Thread(target=_end_failed, args=(rec,), name="hmc-recorder-end", daemon=True).start()

    def _detach(self):
        """Stop taking ticks and withdraw the recording's camera request (other owners'
        requests stay)."""
        rec, self.recorder = self.recorder, None
        session = self.engine.session
        try:
            session.listeners.remove(self._on_tick)
        except ValueError:
            pass
        if rec is not None:
            session.release_camera(CAMERA_OWNER)
        return rec

    def stop(self) -> Path | None:
        if self.recorder is None:
            return None
        self._last_frames()
        rec = self._detach()
        if rec is None:  # it failed while the frames came
            return None
        last = self.engine.session.last
        status = last.task if last is not None and last.task is not None else self.engine.sim.task_status()
        success = bool(status.success if self.outcome is None else self.outcome)
        rec.close(success=success, stages=dict(status.stages))
        source = "checker" if self.outcome is None else "operator"
        self.last_result = {"success": success, "source": source, "stages": dict(status.stages)}
        self.last_path, self.path = self.path, None
        return self.last_path

    def _last_frames(self, timeout: float = FRAME_GRACE) -> None:
        """Wait (at most `timeout` [s] of wall time) for the head-camera frames still
        rendering in the camera process when the recording stops: the loop's next tick is
        the recording's last, and the loop, ticking on, hands the frames still rendering to
        the recorder (`_on_tick`) and says when it has them all, so the recording has every
        frame up to its last tick and none past it. Not on the loop's own thread, nor with
        the loop paused: it would wait for itself (the last tick is then the last one
        heard)."""
        engine = self.engine
        runner = engine.runner
        proc = engine.session.robot.camera_process
        self._frames_in.clear()
        if proc is None or not runner.running or runner.paused.is_set() or runner.on_loop_thread():
            last = engine.session.last
            self._stopped_at = last.state.time if last is not None else engine.sim.time
            engine.session.release_camera(CAMERA_OWNER)
            return
        self._stop_requested = True
        self._frames_in.wait(timeout)

    def _note_frames_in(self) -> None:
        """Tell a waiting `stop` the frames are in once none is still rendering."""
        proc = self.engine.session.robot.camera_process
        if proc is None or not proc.pending or not proc.alive:
            self._frames_in.set()

    def discard(self) -> None:
        rec = self._detach()
        if rec is not None:
            rec.discard()
        self.path = None


def _end_failed(rec) -> None:
    """Close a recorder that failed: its writer process and threads end, its error was said."""
    from hmc_app.record import RecordingError

    try:
        rec.close()
    except RecordingError:
        pass
