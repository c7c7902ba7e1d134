"""The simulation thread: `ControlSession.step` paced to real time, and scene snapshots.

`SimRunner` owns the only thread that steps the simulator (so only the simulator writes
MjData). After every tick it copies what the UI needs (body poses, palm poses, pelvis pose)
into a `SceneSnapshot` under a lock; the render and operator threads read snapshots and
never touch MjData while it is being written. Real-time pacing: the loop sleeps whenever
simulated time runs more than 2 ms ahead of the wall clock, and does not try to catch up
more than 0.1 s after a stall (the sim then runs slower than real time rather than
fast-forwarding).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hmc_app.errors import HmcError
from hmc_app.robot.g1_constants import PALM_SITES
from hmc_app.session import ControlSession
from hmc_app.teleop.loop_priority import BEHIND_TICKS, LOOP_PRIORITY, drop_loop_priority, raise_loop_priority

__all__ = ["SceneSnapshot", "SimRunner", "RateMeter", "TICK_HISTORY", "tick_wait"]

#: Ticks whose compute time `SimRunner.tick_times` keeps (10 s at 500 Hz).
TICK_HISTORY = 5000


@dataclass(frozen=True)
class SceneSnapshot:
    """World-frame poses after tick `tick` at simulated time `time` [s]: body_pos (nbody, 3)
    [m], body_quat (nbody, 4) wxyz; palm_pos (2, 3), palm_rot (2, 3, 3); pelvis_pos (3,),
    pelvis_rot (3, 3); qpos (nq,), mocap_pos (nmocap, 3), mocap_quat (nmocap, 4): the state
    a renderer of its own poses the scene from (the head-camera panel). These are simulator
    ground truth, used for display and for mapping world-frame gizmos into the pelvis frame."""

    tick: int
    time: float
    body_pos: np.ndarray
    body_quat: np.ndarray
    palm_pos: np.ndarray
    palm_rot: np.ndarray
    pelvis_pos: np.ndarray
    pelvis_rot: np.ndarray
    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray


class RateMeter:
    """Events per second over a sliding window of `window` [s] (thread-safe enough: one writer)."""

    def __init__(self, window: float = 1.0) -> None:
        self.window = float(window)
        self._times: list[float] = []

    def tick(self, now: float | None = None) -> None:
        now = time.perf_counter() if now is None else now
        self._times.append(now)
        cut = now - self.window
        while self._times and self._times[0] < cut:
            self._times.pop(0)

    @property
    def rate(self) -> float:
        """The rate now (0 once no event came for a window: an idle meter does not keep
        showing its last rate, e.g. the IK's while a policy drives)."""
        return self.rate_at(time.perf_counter())

    def rate_at(self, now: float) -> float:
        """Events per second over the window that ends at `now` [s, perf_counter's clock]."""
        times = [t for t in list(self._times) if t >= now - self.window]
        if len(times) < 2:
            return 0.0
        span = times[-1] - times[0]
        return (len(times) - 1) / span if span > 0 else 0.0


def tick_wait(wall: float, cpu: float) -> float:
    """The part [s] of a tick of compute time `wall` not spent on the loop thread's CPU
    (`cpu`): waiting for a core or for the interpreter lock."""
    return max(0.0, wall - cpu)


class SimRunner:
    """Steps `session` on a background thread (`start`) or synchronously (`advance`).

    realtime: pace to the wall clock (False: as fast as possible). `hooks`: called on the
    loop thread every `hook_every` ticks with the tick number, after the tick (used by the
    headless lockstep mode to interleave operator ticks; keep it cheap). `before_tick`:
    called on the loop thread before every tick (the page's policy mode acts there, on the
    tick it is due, as a rollout does). priority: the loop thread's SCHED_FIFO priority
    while it runs in real time (0: the default policy; see `loop_priority`); `priority_status`
    says what it got.
    """

    def __init__(self, session: ControlSession, *, realtime: bool = True, priority: int = LOOP_PRIORITY) -> None:
        self.session = session
        self.realtime = bool(realtime)
        self.priority = int(priority)
        self.priority_status = "not started"
        m = session.sim.model
        self._palm_sites = np.array([m.site(s).id for s in PALM_SITES])
        self._pelvis = m.body("pelvis").id
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.paused = threading.Event()
        self.error: str | None = None
        self.tick_rate = RateMeter()
        self._tick_count = 0
        self._rate_t0 = time.perf_counter()
        self.sim_rate = 0.0
        self.hooks: list[Callable[[int], None]] = []
        self.before_tick: list[Callable[[], None]] = []
        self.hook_every = 10
        # Loop health (`hmc bench soak`): the last ticks' (compute time, the loop thread's CPU
        # time in it) [s], one pair per tick (what the first has beyond the second, the tick
        # spent waiting: for a core, or for the interpreter lock another thread held); the
        # ticks begun more than one control period behind the wall clock; the re-anchors
        # after a stall.
        self.tick_times: collections.deque[tuple[float, float]] = collections.deque(maxlen=TICK_HISTORY)
        self.late_ticks = 0
        self.reanchors = 0
        self.ticks_run = 0
        # perf_counter [s] at the end of the first and of the latest tick (None before any):
        # the gap between one runner's last tick and the next one's first is a scene reset's pause.
        self.first_tick_at: float | None = None
        self.last_tick_at: float | None = None
        self._snapshot: SceneSnapshot = self._read_snapshot(-1)

    # -- snapshots ---------------------------------------------------------------------------
    def _read_snapshot(self, tick: int) -> SceneSnapshot:
        d = self.session.sim.data
        return SceneSnapshot(
            tick,
            float(d.time),
            d.xpos.copy(),
            d.xquat.copy(),
            d.site_xpos[self._palm_sites].copy(),
            d.site_xmat[self._palm_sites].reshape(2, 3, 3).copy(),
            d.xpos[self._pelvis].copy(),
            d.xmat[self._pelvis].reshape(3, 3).copy(),
            d.qpos.copy(),
            d.mocap_pos.copy(),
            d.mocap_quat.copy(),
        )

    def _take_snapshot(self, tick: int) -> None:
        snap = self._read_snapshot(tick)
        with self._lock:
            self._snapshot = snap

    def recent_tick_seconds(self, last: int) -> list[float]:
        """The compute times [s] of the `last` ticks kept (oldest first)."""
        return [wall for wall, _ in self.recent_ticks(last)]

    def recent_tick_waits(self, last: int) -> list[float]:
        """Of the `last` ticks kept (oldest first), the time [s] each spent not running on
        the loop's thread: its compute time less its thread CPU time."""
        return [tick_wait(wall, cpu) for wall, cpu in self.recent_ticks(last)]

    def recent_ticks(self, last: int) -> list[tuple[float, float]]:
        """The `last` ticks kept (oldest first): (compute time, loop thread CPU time) [s],
        read in one copy, so the two always belong to the same ticks."""
        return list(self.tick_times)[-last:] if last > 0 else []

    def tick_p99_ms(self, last: int) -> float:
        """The 99th percentile [ms] of the compute time of the `last` ticks kept (nan with
        none)."""
        recent = self.recent_tick_seconds(last)
        return 1e3 * float(np.percentile(recent, 99)) if recent else float("nan")

    def snapshot(self) -> SceneSnapshot:
        with self._lock:
            return self._snapshot

    # -- stepping ----------------------------------------------------------------------------
    def _one_tick(self) -> None:
        start = time.perf_counter()
        cpu = time.thread_time()
        for hook in self.before_tick:
            hook()
        rec = self.session.step()
        self._take_snapshot(rec.tick)
        self._tick_count += 1
        now = time.perf_counter()
        self.tick_times.append((now - start, time.thread_time() - cpu))
        self.ticks_run += 1
        self.last_tick_at = now
        if self.first_tick_at is None:
            self.first_tick_at = now
        if now - self._rate_t0 >= 0.5:
            self.sim_rate = self._tick_count / (now - self._rate_t0)
            self._tick_count, self._rate_t0 = 0, now
        if self.hooks and rec.tick % self.hook_every == 0:
            for hook in self.hooks:
                hook(rec.tick)

    def advance(self, seconds: float) -> None:
        """Run `seconds` of simulated time now, on the calling thread (no pacing). Only when
        the background thread is not running."""
        if self.running:
            raise HmcError("SimRunner.advance while the background thread runs")
        for _ in range(int(round(seconds / self.session.sim.control_dt))):
            self._one_tick()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="hmc-sim", daemon=True)
        self._thread.start()

    def on_loop_thread(self) -> bool:
        """The caller is the loop's own thread (a listener, a before-tick hook)."""
        return self._thread is not None and threading.current_thread() is self._thread

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._thread = None

    def _loop(self) -> None:
        try:
            self._run()
        finally:  # this thread rendered the head camera: its renderer is closed here, not by
            self.session.robot.close()  # the garbage collector on another thread (EGL_BAD_ACCESS)

    def _run(self) -> None:
        dt = self.session.sim.control_dt
        fifo, self.priority_status = raise_loop_priority(self.priority if self.realtime else 0)
        unslept = 0  # ticks in a row without a sleep
        wall0 = time.perf_counter()
        sim0 = self.session.sim.time
        while not self._stop.is_set():
            if self.paused.is_set() or self.error is not None:
                time.sleep(0.02)
                wall0, sim0 = time.perf_counter(), self.session.sim.time
                unslept = 0
                continue
            try:
                self._one_tick()
            except Exception as exc:  # an unstable simulation stops the loop, the UI says why
                self.error = f"{type(exc).__name__}: {exc}"
                continue
            if self.realtime:
                ahead = (self.session.sim.time - sim0) - (time.perf_counter() - wall0)
                if ahead > dt:
                    time.sleep(ahead)
                    unslept = 0
                    continue
                unslept += 1
                if fifo and unslept > BEHIND_TICKS:
                    self.priority_status = drop_loop_priority(f"{unslept} ticks in a row without a sleep")
                    fifo = False
                if ahead < -dt:
                    self.late_ticks += 1
                    if ahead < -0.1:  # fell behind (stall): re-anchor instead of fast-forwarding
                        self.reanchors += 1
                        wall0, sim0 = time.perf_counter(), self.session.sim.time
