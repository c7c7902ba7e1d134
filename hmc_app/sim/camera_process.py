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
buffer and the slot's number sent back. `submit` never waits: when every slot is busy (the
renderer fell behind) the frame is dropped and counted. A frame is the same image the
loop's own renderer would give for that tick (same model, same renderer, same state).

If the child dies or fails, `error` says why and `submit`/`poll` report nothing more; the
owner (`SimRobot`) then renders on its own thread again.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing import shared_memory

import numpy as np

__all__ = ["CameraProcess", "SLOTS"]

#: Frames in flight at once (at 25 Hz and ~18 ms a frame, one is the usual).
SLOTS = 4
#: Threads Mesa's software rasteriser (llvmpipe) may use in the child (`LP_NUM_THREADS`,
#: unless set already): one, so a frame never takes every core from the control loop.
RENDER_THREADS = 1


def _serve(conn, model, camera: str, size: tuple[int, int], state_name: str, image_name: str) -> None:
    """The child: render the slot it is told, answer with the slot, until "close"."""
    import mujoco

    os.environ.setdefault("LP_NUM_THREADS", str(RENDER_THREADS))  # before the GL context exists
    state_shm = shared_memory.SharedMemory(name=state_name)  # the parent's tracker owns them
    image_shm = shared_memory.SharedMemory(name=image_name)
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

    `submit(time, data)` hands a state over (returns False when it was dropped);
    `poll()` returns the oldest finished frame as (time [s], image (H, W, 3) uint8), or
    None. `dropped` counts the frames dropped because the renderer was behind."""

    def __init__(self, model, camera: str, size: tuple[int, int]) -> None:
        self.size = (int(size[0]), int(size[1]))
        self._nq, self._nm = model.nq, model.nmocap
        width = self._nq + 7 * self._nm
        self._state_shm = shared_memory.SharedMemory(create=True, size=SLOTS * width * 8)
        self._image_shm = shared_memory.SharedMemory(create=True, size=SLOTS * self.size[0] * self.size[1] * 3)
        self._states = np.ndarray((SLOTS, width), dtype=np.float64, buffer=self._state_shm.buf)
        self._images = np.ndarray((SLOTS, *self.size, 3), dtype=np.uint8, buffer=self._image_shm.buf)
        self._times = [0.0] * SLOTS
        self._free = list(range(SLOTS))
        self._done: list[int] = []  # finished, in submission order
        self._busy: list[int] = []  # submitted, in order
        self.dropped = 0
        self.error: str | None = None
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(  # the child renders with this process's MUJOCO_GL
            target=_serve,
            args=(child, model, camera, self.size, self._state_shm.name, self._image_shm.name),
            name="hmc-head-camera",
            daemon=True,
        )
        self._process.start()
        child.close()
        self._ready = False

    @property
    def alive(self) -> bool:
        return self.error is None

    def submit(self, time: float, data) -> bool:
        """Hand over the state of `data` (MjData) at `time` [s]; False when dropped (no
        free slot) or the process has failed."""
        if self.error is not None:
            return False
        self._collect()
        if not self._free:
            self.dropped += 1
            return False
        slot = self._free.pop(0)
        s = self._states[slot]
        nq, nm = self._nq, self._nm
        s[:nq] = data.qpos
        if nm:
            s[nq : nq + 3 * nm] = data.mocap_pos.ravel()
            s[nq + 3 * nm :] = data.mocap_quat.ravel()
        self._times[slot] = float(time)
        try:
            self._conn.send(("render", slot))
        except OSError as exc:
            self._fail(f"the head-camera process is gone ({exc})")
            return False
        self._busy.append(slot)
        return True

    def poll(self) -> tuple[float, np.ndarray] | None:
        """The oldest finished frame (time [s], a copy of the image), or None."""
        if self.error is not None:
            return None
        self._collect()
        if not self._done:
            return None
        slot = self._done.pop(0)
        frame = (self._times[slot], self._images[slot].copy())
        self._free.append(slot)
        return frame

    @property
    def pending(self) -> int:
        """Frames submitted and not yet returned by `poll`."""
        return len(self._busy) + len(self._done)

    def _collect(self) -> None:
        if not self._busy and self._ready:
            return
        try:
            while self._conn.poll():
                kind, value = self._conn.recv()
                if kind == "ready":
                    self._ready = True
                elif kind == "done":
                    self._busy.remove(value)
                    self._done.append(value)
                else:
                    self._fail(f"the head-camera process failed: {value}")
                    return
        except (EOFError, OSError):
            self._fail("the head-camera process ended")

    def _fail(self, why: str) -> None:
        self.error = why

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

    def close(self) -> None:
        """Stop the child and free the shared memory."""
        if self._process.is_alive():
            try:
                self._conn.send(("close", None))
            except OSError:
                pass
            self._process.join(10)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(5)
        self._conn.close()
        del self._states, self._images
        for shm in (self._state_shm, self._image_shm):
            shm.close()
            try:
                shm.unlink()
            except FileNotFoundError:
                pass
