"""`CameraProcess`: the head camera rendered in a process of its own, off the control loop.

A software renderer takes about 18 ms for a 240 x 424 frame, nine 2 ms control periods:
rendered on the loop's thread, every camera tick comes late. Here the loop hands the
tick's state over and goes on; a child process (spawned: it inherits no threads or locks)
poses its own copy of the model from that state and renders, and the frame comes back a
few ticks later stamped with the time of the tick it shows, as a real camera's frames come
with their capture time after their latency.

What the camera sees depends on the state only through `qpos`, `mocap_pos` and
`mocap_quat` (kinematics, `mj_kinematics` + `mj_camlight`, then `mjv_updateScene`), so that
is all that is handed over: written into one of `SLOTS` shared-memory slots, the slot's
number sent through a pipe. The frame is written by the child into the slot's image
buffer and the slot's number sent back. `submit` never waits: a state that finds the
child not ready yet or every slot busy waits in a queue (a copy of a few hundred numbers)
and is rendered when its turn comes. Past `WAITING` waiting states, and after the child
died or failed (`error` says why), it says no and the owner (`SimRobot`) renders that
frame on its own thread, as without a process, and queues the image behind the frames in
flight: frames come back in tick order. A frame is MuJoCo's render of its tick's state
(same model, same renderer). Only frames in flight or waiting when the child dies are
lost.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import os
import threading
from multiprocessing import shared_memory

import numpy as np

__all__ = ["CameraProcess", "SLOTS", "WAITING", "RENDER_THREADS"]

#: Frames in flight at once (at 25 Hz and ~18 ms a frame, one is the usual).
SLOTS = 4
#: States that may wait for a slot or for the child to be ready (4 s at 25 Hz); past
#: that the caller renders the frame itself.
WAITING = 100
#: Threads Mesa's software rasteriser (llvmpipe) may use in the child (`LP_NUM_THREADS`,
#: unless set already): one, so a frame never takes every core from the control loop.
RENDER_THREADS = 1
#: The child's scheduling niceness above its parent's: with the cores busy, the 500 Hz loop
#: (and the recorder) go first; a frame waits a little longer (it carries its tick's time).
CHILD_NICE = 10


def _serve(conn, model, camera: str, size: tuple[int, int], state_name: str, image_name: str) -> None:
    """The child: render the slot it is told, answer with the slot, until "close"."""
    import mujoco

    os.environ.setdefault("LP_NUM_THREADS", str(RENDER_THREADS))  # before the GL context exists
    try:
        os.nice(CHILD_NICE)
    except OSError:  # a platform without it: the child runs at its parent's priority
        pass
    try:
        state_shm = shared_memory.SharedMemory(name=state_name)  # the parent's tracker owns them
        image_shm = shared_memory.SharedMemory(name=image_name)
    except FileNotFoundError:  # the parent closed before this child started (a scene reset): nothing to do
        return
    nq, nm = model.nq, model.nmocap
    states = np.ndarray((SLOTS, nq + 7 * nm), dtype=np.float64, buffer=state_shm.buf)
    images = np.ndarray((SLOTS, size[0], size[1], 3), dtype=np.uint8, buffer=image_shm.buf)
    try:
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, height=size[0], width=size[1])
        conn.send(("ready", None))
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                break
            slot = int(msg[1])
            s = states[slot]
            data.qpos[:] = s[:nq]
            data.mocap_pos[:] = s[nq : nq + 3 * nm].reshape(nm, 3)
            data.mocap_quat[:] = s[nq + 3 * nm :].reshape(nm, 4)
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            renderer.update_scene(data, camera=camera)
            images[slot] = renderer.render()
            conn.send(("done", slot))
        renderer.close()
    except EOFError:
        pass
    except Exception as exc:  # the parent reads it and renders on its own again
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass
    finally:
        del states, images
        state_shm.close()
        image_shm.close()


class CameraProcess:
    """Renders `camera` of `model` at `size` (height, width) in a child process.

    `submit(time, data)` hands a state over (False: the caller renders it itself);
    `poll()` returns the oldest frame once it is finished, as (time [s], image (H, W, 3)
    uint8), or None. `queue(time, image)` puts a frame the caller rendered itself behind
    those in flight, so frames always come back in the order of their ticks. `behind`
    counts the submissions refused because every slot was busy (the renderer behind)."""

    def __init__(self, model, camera: str, size: tuple[int, int]) -> None:
        self.size = (int(size[0]), int(size[1]))
        self._nq, self._nm = model.nq, model.nmocap
        width = self._nq + 7 * self._nm
        self._state_shm = shared_memory.SharedMemory(create=True, size=SLOTS * width * 8)
        self._image_shm = shared_memory.SharedMemory(create=True, size=SLOTS * self.size[0] * self.size[1] * 3)
        self._states = np.ndarray((SLOTS, width), dtype=np.float64, buffer=self._state_shm.buf)
        self._images = np.ndarray((SLOTS, *self.size, 3), dtype=np.uint8, buffer=self._image_shm.buf)
        self._free = list(range(SLOTS))
        # every frame not yet returned, in tick order: [time, image or None, state or None]
        self._frames: collections.deque[list] = collections.deque()
        self._rendering: dict[int, list] = {}  # slot -> its entry in _frames
        self._waiting: collections.deque[list] = collections.deque()  # entries not yet sent
        self.behind = 0
        self.error: str | None = None
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(  # the child renders with this process's MUJOCO_GL
            target=_serve,
            args=(child, model, camera, self.size, self._state_shm.name, self._image_shm.name),
            name="hmc-head-camera",
            daemon=True,
        )
        self._ready = False
        self._closed = False

        self._start_error: str | None = None

        def start() -> None:  # the child's start reads the model's pickle: seconds on a busy machine
            try:
                self._process.start()
            except BaseException as exc:  # reported by the next poll (`error`)
                self._start_error = f"the head-camera process did not start ({type(exc).__name__}: {exc})"
            finally:
                child.close()

        self._starter = threading.Thread(target=start, name="hmc-head-camera-start", daemon=True)
        self._starter.start()

    @property
    def ready(self) -> bool:
        """The child has opened its renderer (frames go to it from now on)."""
        self._collect()
        return self._ready

    @property
    def alive(self) -> bool:
        return self.error is None

    def submit(self, time: float, data) -> bool:
        """Hand over the state of `data` (MjData) at `time` [s]; never waits. The state is
        copied and rendered as soon as the child is ready and a slot is free (it starts in
        the background: importing MuJoCo and opening its GL context take a second or
        more). False when the caller must render this frame itself (and `queue` it if
        `pending`): more than `WAITING` states already wait (the renderer far behind;
        counted in `behind`), or the process has failed."""
        if self.error is not None:
            return False
        self._collect()
        if len(self._waiting) >= WAITING:
            self.behind += 1
            return False
        nq, nm = self._nq, self._nm
        state = np.empty(nq + 7 * nm)
        state[:nq] = data.qpos
        if nm:
            state[nq : nq + 3 * nm] = data.mocap_pos.ravel()
            state[nq + 3 * nm :] = data.mocap_quat.ravel()
        entry = [float(time), None, state]
        self._frames.append(entry)
        self._waiting.append(entry)
        self._dispatch()
        return self.error is None

    def _dispatch(self) -> None:
        """Send waiting states to free slots, oldest first."""
        while self._ready and self._free and self._waiting and self.error is None:
            entry = self._waiting.popleft()
            slot = self._free.pop(0)
            self._states[slot] = entry[2]
            try:
                self._conn.send(("render", slot))
            except OSError as exc:
                self._free.append(slot)
                self._waiting.appendleft(entry)  # dropped with the others by _fail
                self._fail(f"the head-camera process is gone ({exc})")
                return
            self._rendering[slot] = entry
            entry[2] = None  # the slot holds it now

    def queue(self, time: float, image: np.ndarray) -> None:
        """A frame rendered by the caller, returned by `poll` after those in flight."""
        self._frames.append([float(time), image, None])

    def poll(self) -> tuple[float, np.ndarray] | None:
        """The oldest frame (time [s], a copy of the image) once it is finished, or None."""
        self._collect()
        if self._frames and self._frames[0][1] is not None:
            t, image, _ = self._frames.popleft()
            return t, image
        return None

    @property
    def pending(self) -> int:
        """Frames submitted or queued and not yet returned by `poll`."""
        return len(self._frames)

    def _collect(self) -> None:
        if (self._ready and not self._rendering and not self._waiting) or self.error is not None:
            return
        if self._start_error is not None:
            self._fail(self._start_error)
            return
        try:
            while self._conn.poll():
                kind, value = self._conn.recv()
                if kind == "ready":
                    self._ready = True
                    self._dispatch()
                elif kind == "done":
                    entry = self._rendering.pop(value)
                    entry[1] = self._images[value].copy()
                    self._free.append(value)
                    self._dispatch()
                else:
                    self._fail(f"the head-camera process failed: {value}")
                    return
        except (EOFError, OSError):
            self._fail("the head-camera process ended")

    def _fail(self, why: str) -> None:
        """Stop using the process; the frames it was rendering are dropped (the caller
        renders from now on)."""
        self.error = why
        for entry in [*self._rendering.values(), *self._waiting]:
            self._frames.remove(entry)
        self._rendering.clear()
        self._waiting.clear()

    def wait(self, timeout: float = 30.0) -> tuple[float, np.ndarray] | None:
        """Block until the oldest pending frame is back (for tests and a clean close)."""
        import time as _time

        end = _time.monotonic() + timeout
        while self.pending and self.error is None and _time.monotonic() < end:
            frame = self.poll()
            if frame is not None:
                return frame
            self._conn.poll(0.01)
        return self.poll()

    def finish(self, timeout: float, render) -> list[tuple[float, np.ndarray]]:
        """Every frame not yet returned, in tick order, once done (time [s], image): what a
        recording's last ticks still need. Frames the child does not finish within
        `timeout` [s] (or at all: it failed) are rendered by `render(state)`, the state
        as submitted (qpos, mocap positions, mocap quaternions), so none is lost."""
        import time as _time

        slots = {id(entry): slot for slot, entry in self._rendering.items()}
        left = []  # every pending entry with the state it shows (its own, or its slot's)
        for entry in self._frames:
            state = entry[2]
            if entry[1] is None and state is None and id(entry) in slots:
                state = self._states[slots[id(entry)]].copy()
            left.append((entry, state))
        out: list[tuple[float, np.ndarray]] = []
        end = _time.monotonic() + timeout
        while left and self.error is None and _time.monotonic() < end:
            frame = self.poll()
            if frame is None:
                try:
                    self._conn.poll(0.01)
                except (EOFError, OSError):
                    self._fail("the head-camera process ended")
                continue
            out.append(frame)
            left.pop(0)
        for entry, state in left:  # the child failed or is too slow: render the rest here
            image = entry[1] if entry[1] is not None else render(state)
            out.append((entry[0], image))
        self._frames.clear()
        self._waiting.clear()
        return out

    def close(self) -> None:
        """Tell the child to stop and free the shared memory (the child's mapping stays
        valid until it exits); a thread waits for the child to end, so the caller (the
        loop, a scene reset) does not."""
        if self._closed:
            return
        self._closed = True
        self.error = self.error or "closed"
        try:
            self._conn.send(("close", None))
        except OSError:
            pass
        del self._states, self._images
        for shm in (self._state_shm, self._image_shm):
            shm.close()
            try:
                shm.unlink()
            except FileNotFoundError:
                pass
        process, starter, conn = self._process, self._starter, self._conn

        def reap() -> None:
            starter.join()
            if process.pid is None:  # it never started (`error` says why)
                conn.close()
                return
            process.join(10)
            if process.is_alive():
                process.kill()
                process.join(5)
            conn.close()

        threading.Thread(target=reap, name="hmc-head-camera-reaper", daemon=True).start()
