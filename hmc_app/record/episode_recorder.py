"""EpisodeRecorder: one MCAP file per episode, written while the 500 Hz loop runs.

Use it as a `ControlSession` listener::

    rec = EpisodeRecorder("demo_01", meta=EpisodeMeta.from_session(session))
    session.listeners.append(rec.on_tick)      # or rec.attach(session)
    ...
    rec.event("mode", expert="hybrid")         # operator events, from any thread
    path = rec.close(success=True, stages={"grasped": True})

Why a process: JSON-encoding ~270 numbers per tick costs ~100-200 us of Python, as much as
a fifth of a control tick, and a writer *thread* would still hold the GIL the loop needs.
So `on_tick` only copies the tick's numbers into one row of a block (a few microseconds)
and appends the tick's other items (commands, images, task status, events) to a list, in
order; every `block_ticks` ticks the block and that list go, as one item, over a bounded
queue to a feeder thread that pipes them to a writer process (`_writer_process`, no
MuJoCo) that encodes (orjson), compresses (zstd chunks, JPEG images) and writes. One
hand-over per block, not one per command, matters: every hand-over wakes the feeder, whose
pickling then competes with the loop for the GIL (MuJoCo releases it in `mj_step` and has
to win it back). Nothing is dropped: when the writer falls `queue_size` blocks behind,
`on_tick` waits, and ``hmc.result`` counts the waits. Measured in `hmc bench record`.

Crash safety: the writer finishes a chunk and flushes it to the OS every `chunk_seconds`
[s] of robot time, so a recording killed with SIGKILL (even together with its writer)
leaves a file whose complete chunks read back (`read_episode(path, recover=True)`). If only
the recording process dies, the writer notices, writes what it received and the MCAP
summary, but no ``hmc.result``: the file still counts as not closed cleanly.
"""

from __future__ import annotations

import collections
import json
import os
import pickle
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

import hmc_app
from hmc_app.record import schema as S
from hmc_app.record.episode_meta import (
    DEFAULT_RECORDINGS_DIR,
    EpisodeMeta,
    RecordingError,
    default_episode_name,
    recording_path,
)

__all__ = ["EpisodeRecorder"]


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _resolve_path(path: str | Path | None, folder: str | Path | None, task: str) -> Path:
    if path is None:
        return recording_path(default_episode_name(task), folder)
    p = Path(path)
    if p.name == str(path):  # a bare name: inside the recordings folder
        return recording_path(str(path), folder)
    if folder is not None:
        raise RecordingError(
            f"give either a bare recording name with folder=, or a path; got {path!r} and folder={folder!r}"
        )
    if p.suffix != ".mcap":
        raise RecordingError(f"{p}: a recording's file name must end in .mcap")
    if not p.parent.is_dir():
        raise RecordingError(f"{p}: the folder {p.parent} does not exist")
    return p.resolve()


class EpisodeRecorder:
    """Records one episode to `path` (a bare name goes into `folder`, default
    `DEFAULT_RECORDINGS_DIR`; None: a name from the task and the time).

    meta: `EpisodeMeta` or a dict of its fields; overwrite: replace an existing file;
    chunk_seconds: robot time [s] between chunk flushes (bounds what a crash loses);
    jpeg_quality: 1..95; image_every: keep every n-th head-camera image the session
    renders; block_ticks: ticks per hand-over to the writer; queue_size: hand-overs the
    writer may fall behind before `on_tick` waits.
    """

    def __init__(
        self,
        path: str | Path | None = None,
        *,
        meta: EpisodeMeta | dict | None = None,
        folder: str | Path | None = None,
        overwrite: bool = False,
        chunk_seconds: float = 0.5,
        jpeg_quality: int = 85,
        image_every: int = 1,
        block_ticks: int = 50,
        queue_size: int = 256,
    ) -> None:
        if meta is None:
            meta = EpisodeMeta()
        elif isinstance(meta, dict):
            meta = EpisodeMeta.from_dict(meta)
        elif not isinstance(meta, EpisodeMeta):
            raise RecordingError("EpisodeRecorder meta must be an EpisodeMeta or a dict")
        if not (np.isfinite(chunk_seconds) and chunk_seconds > 0):
            raise RecordingError("EpisodeRecorder chunk_seconds must be positive")
        if not 1 <= int(jpeg_quality) <= 95:
            raise RecordingError("EpisodeRecorder jpeg_quality must be in 1..95")
        if int(image_every) < 1 or int(block_ticks) < 1:
            raise RecordingError("EpisodeRecorder image_every and block_ticks must be at least 1")
        self.meta = meta
        if path is None and folder is None:
            DEFAULT_RECORDINGS_DIR.mkdir(parents=True, exist_ok=True)
        self.path = _resolve_path(path, folder, meta.task)
        try:  # reserve the name now, so a clash is reported here and not by the writer
            with open(self.path, "wb" if overwrite else "xb"):
                pass
        except FileExistsError:
            raise RecordingError(
                f"{self.path}: a recording with this name exists (pass overwrite=True to replace it)"
            ) from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create the recording: {exc.strerror or exc}") from None
        self.start_time_ns = time.time_ns()
        from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS

        self.joints = tuple(UPPER_BODY_JOINTS)
        episode = meta.to_record()
        episode.update(
            schema_version=str(S.SCHEMA_VERSION),
            software_version=hmc_app.__version__,
            start_time_ns=str(self.start_time_ns),
            experts=json.dumps(list(S.EXPERTS)),
            joints=json.dumps(list(self.joints)),
            created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.start_time_ns / 1e9)),
        )
        options = dict(chunk_seconds=float(chunk_seconds), jpeg_quality=int(jpeg_quality), image_every=int(image_every))
        env = dict(os.environ)
        root = str(Path(hmc_app.__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "hmc_app.record._writer_process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            cwd=root,
        )
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_size)))
        self._replies: queue.Queue = queue.Queue()
        self._feeder = threading.Thread(target=self._feed, name=f"hmc-recorder-feed:{self.path.name}", daemon=True)
        self._reader = threading.Thread(
            target=self._read_replies, name=f"hmc-recorder-replies:{self.path.name}", daemon=True
        )
        self._error: str | None = None
        self._queue.put(
            {
                "path": str(self.path),
                "start_ns": self.start_time_ns,
                "episode": episode,
                "joints": list(self.joints),
                "options": options,
            }
        )
        self._feeder.start()
        self._reader.start()
        self.block_ticks = int(block_ticks)
        self._block: np.ndarray | None = None
        self._modes: list[str] = []
        self._pending: list = []  # this block's items, in order, handed over with it
        self._events: collections.deque = collections.deque()  # from any thread; drained by the loop
        self._n = 0
        self._unsent = 0  # ticks taken since the last hand-over
        self._closed = False
        self._failed = False
        self._session = None
        self._last_time = 0.0
        self._first_time: float | None = None  # [s] the first tick recorded
        self._last_image = -np.inf  # [s] the time of the last image recorded
        self._last_cmd = None
        self._last_wb = None
        self._last_profiles = None
        self._last_task = None
        self.ticks = 0
        self.queue_waits = 0
        self.images = 0

    # -- loop side --------------------------------------------------------------------
    def attach(self, session) -> EpisodeRecorder:
        """Add `on_tick` to `session.listeners`; `close()` and `discard()` remove it."""
        session.listeners.append(self.on_tick)
        self._session = session
        return self

    def detach(self) -> None:
        """Stop listening to the session (`attach` again to go on); the file stays open."""
        if self._session is not None:
            try:
                self._session.listeners.remove(self.on_tick)
            except ValueError:
                pass
            self._session = None

    @property
    def writer_pid(self) -> int:
        """The writer process's id (what a fault injection or a monitor looks at)."""
        return self._proc.pid

    @property
    def backlog(self) -> int:
        """Hand-overs waiting for the feeder thread (0: the writer process has them all)."""
        return self._queue.qsize()

    def on_tick(self, rec) -> None:
        """A `ControlSession` listener: take one `TickRecord` (ignored once closed)."""
        if self._closed or self._failed:
            return
        if self._error is not None:
            self._failed = True  # say it once; close() says it again
            raise RecordingError(f"{self.path}: recording failed: {self._error}")
        self._take_events()
        st, m = rec.state, rec.motor
        t = float(st.time)
        self._last_time = t
        cmd = rec.command
        if cmd is not None and cmd is not self._last_cmd:
            self._send_command(t, cmd)
        if rec.task is not None:
            self._last_task = rec.task
            s = rec.task
            self._pending.append(
                (
                    "task",
                    t,
                    {
                        "success": bool(s.success),
                        "failure": s.failure,
                        "timed_out": bool(getattr(s, "timed_out", False)),
                        "stages": {str(k): bool(v) for k, v in s.stages.items()},
                        "metrics": {str(k): float(v) for k, v in s.metrics.items()},
                    },
                )
            )
        if self._first_time is None:
            self._first_time = t
        if st.rgb is not None:
            self.add_image(t if st.rgb_time is None else float(st.rgb_time), st.rgb)  # stamped with its tick's time
        scene = getattr(rec, "scene_qpos", None)
        if scene is not None:
            self._pending.append(("scene", t, scene))
        block = self._block
        if block is None:
            block = self._block = self._start_layout(rec)
        row = block[self._n]
        row[0] = t
        row[1] = rec.tick
        row[2] = -1 if cmd is None else cmd.modality
        # One copy for the rest of the row, in the layout's order (`_start_layout`).
        np.concatenate(
            (
                st.q,
                st.dq,
                st.tau,
                st.imu_quat,
                st.imu_gyro,
                st.imu_acc,
                st.motor_temperature,
                m.packed.ravel(),
                rec.weights,
                rec.palm_wrench_estimate.ravel(),
                rec.palm_force_truth.ravel(),
            ),
            out=row[3:],
        )
        self._modes.append(rec.mode)
        self._n += 1
        self.ticks += 1
        self._unsent += 1
        # Counted since the last hand-over, not in the block: a command closes the block's
        # rows early (to keep ticks and commands in order), and at 50 Hz commands would
        # otherwise keep every tick in memory until close, none of it crash-safe on disk.
        if self._unsent >= self.block_ticks:
            self._hand_over()

    def add_image(self, time: float, rgb: np.ndarray) -> None:
        """A head-camera image of the tick at `time` [s] (one that arrives after its tick:
        the camera process's last frames at the end of an episode). Left out: one from
        before the recording's first tick, or older than the last image taken (policy
        mode's start)."""
        if self._closed or self._failed or self._first_time is None:
            return
        if time >= max(self._first_time, self._last_image):
            self._pending.append(("image", float(time), rgb))
            self._last_image = time

    def _start_layout(self, rec) -> np.ndarray:
        st = rec.state
        nj = len(st.q)
        sizes = [
            ("time", 1),
            ("tick", 1),
            ("modality", 1),
            ("q", nj),
            ("dq", nj),
            ("tau", nj),
            ("imu_quat", 4),
            ("imu_gyro", 3),
            ("imu_acc", 3),
            ("motor_temperature", len(st.motor_temperature)),
            ("q_d", nj),
            ("dq_d", nj),
            ("kp", nj),
            ("kd", nj),
            ("tau_ff", nj),
            ("weights", len(rec.weights)),
            ("wrench", 12),
            ("force_truth", 6),
        ]
        # on_tick fills rows in this order; q_d .. tau_ff are MotorCommand.packed's rows.
        block = np.empty((self.block_ticks, sum(size for _, size in sizes)))
        self._pending.append(("layout", sizes))
        return block

    def _take_events(self) -> None:
        """Move the events other threads queued into this block's items, in order."""
        while self._events:
            self._pending.append(self._events.popleft())

    def _flush_block(self) -> None:
        """Close the rows so far into a "ticks" item (keeping ticks and other items in order)."""
        if self._n:
            assert self._block is not None  # rows are counted only once on_tick made the block
            self._pending.append(("ticks", self._block[: self._n].copy(), self._modes))
            self._modes = []
            self._n = 0

    def _hand_over(self) -> None:
        """Send this block's items to the writer as one queue item."""
        self._flush_block()
        self._unsent = 0
        if self._pending:
            items, self._pending = self._pending, []
            self._send(("batch", items))

    def _send_command(self, t: float, cmd) -> None:
        self._flush_block()  # keep ticks and commands in order
        self._last_cmd = cmd
        tg = cmd.targets
        self._pending.append(
            (
                "command",
                t,
                {
                    "modality": int(cmd.modality),
                    "weights": np.asarray(cmd.weights, dtype=float),
                    "q_d": tg.q_d,
                    "dq_d": tg.dq_d,
                    "palm_position": tg.palm_position,
                    "palm_rotation": tg.palm_rotation,
                    "palm_velocity": tg.palm_velocity,
                },
            )
        )
        if cmd.whole_body != self._last_wb:
            self._last_wb = cmd.whole_body
            self._pending.append(("whole_body", t, dict(vars(cmd.whole_body))))
        if cmd.profiles is not self._last_profiles:  # values are compared by the writer
            self._last_profiles = cmd.profiles
            self._pending.append(("profiles", t, cmd.profiles.gains()))

    def event(self, kind: str, **data: Any) -> None:
        """Record an operator event (mode switch, slider change, e-stop, ...) at the robot
        time of the latest tick; `data` must be JSON-serialisable (numpy arrays are fine).
        Safe from any thread: it is stored with the next tick (at the latest tick's time)."""
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is closed")
        if not isinstance(kind, str) or not kind:
            raise RecordingError("an event's kind must be a non-empty string")
        try:
            payload = json.dumps(
                {"time": self._last_time, "kind": kind, "data": data},
                separators=(",", ":"),
                default=_json_default,
                allow_nan=False,
            ).encode()
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"event {kind!r}: its data cannot be stored as JSON ({exc})") from None
        self._events.append(("event", self._last_time, payload))

    def _send(self, item) -> None:
        try:
            self._queue.put_nowait(item)
            return
        except queue.Full:
            self.queue_waits += 1
        while True:
            if self._error is not None or self._proc.poll() is not None:
                raise RecordingError(f"{self.path}: recording failed: {self._error or 'the writer process ended'}")
            try:
                self._queue.put(item, timeout=0.5)
                return
            except queue.Full:
                continue

    def _feed(self) -> None:
        """Feeder thread: pickle and pipe items to the writer (the pipe write releases the GIL)."""
        pipe = self._proc.stdin
        assert pipe is not None  # Popen(stdin=PIPE)
        try:
            while True:
                item = self._queue.get()
                if item is None:
                    break
                body = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
                pipe.write(len(body).to_bytes(8, "little"))
                pipe.write(body)
                if isinstance(item, tuple) and item[0] in ("close", "discard"):
                    pipe.flush()
        except (BrokenPipeError, OSError, ValueError) as exc:
            self._error = self._error or f"the writer process is gone ({exc})"
            while self._queue.get() is not None:  # keep producers from blocking
                pass
        finally:
            try:
                pipe.close()
            except (BrokenPipeError, OSError, ValueError):
                pass

    def _read_replies(self) -> None:
        assert self._proc.stdout is not None  # Popen(stdout=PIPE)
        for raw in self._proc.stdout:
            line = raw.decode(errors="replace").rstrip("\n")
            if line.startswith("error "):
                self._error = line[6:]
            self._replies.put(line)
        self._replies.put("eof")

    # -- ending -----------------------------------------------------------------------
    def close(self, success: bool | None = None, stages: dict | None = None) -> Path:
        """Write what is pending, the result metadata (success and stage flags; by default
        the last task status the session sampled) and the MCAP summary; returns the path."""
        if self._closed:
            return self.path
        last = self._last_task
        if success is None and last is not None:
            success = bool(last.success)
        if stages is None and last is not None:
            stages = dict(last.stages)
        result = {
            "success": "unknown" if success is None else ("true" if success else "false"),
            "stages": json.dumps({str(k): bool(v) for k, v in (stages or {}).items()}),
            "failure": "" if last is None or last.failure is None else str(last.failure),
            "ticks": str(self.ticks),
            "duration": repr(self._last_time),
            "queue_waits": str(self.queue_waits),
            "closed_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        self._finish(("close", result))
        return self.path

    def discard(self) -> None:
        """Stop recording and delete the file."""
        if not self._closed:
            try:
                self._finish(("discard",))
            except RecordingError:
                pass
        self.path.unlink(missing_ok=True)

    def _finish(self, final) -> None:
        self._closed = True
        self.detach()
        try:
            if self._error is None:
                self._take_events()
                self._hand_over()
                self._send(final)
        except RecordingError:
            pass
        self._queue.put(None)  # the feeder closes the pipe after the final item
        reply = None
        deadline = time.monotonic() + 300
        while reply is None and time.monotonic() < deadline:
            try:
                line = self._replies.get(timeout=0.5)
            except queue.Empty:
                continue
            if line.startswith("closed "):
                reply = int(line.split()[1])
            elif line == "eof":
                break
        try:
            self._proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._feeder.join(timeout=5)
        self._reader.join(timeout=5)
        if reply is not None:
            self.images = reply
        if self._error is not None or reply is None:
            raise RecordingError(
                f"{self.path}: recording failed: {self._error or 'the writer process ended unexpectedly'}"
            )

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()
