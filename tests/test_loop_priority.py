"""The page's simulation loop runs under SCHED_FIFO where the system permits it, passes
no real-time priority to the threads it starts, and drops the priority when its ticks
cannot keep up (a FIFO thread that never sleeps would starve the rest of its core)."""

from __future__ import annotations

import os
import threading
import time

import pytest

from hmc_app.session import ControlSession
from hmc_app.sim.simulation import Simulation
from hmc_app.teleop.loop_priority import LOOP_PRIORITY
from hmc_app.teleop.runner import SimRunner

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no POSIX scheduling on this system")


def _fifo_permitted() -> bool:
    """Whether this process may put a thread under SCHED_FIFO (tried on a thread of its own)."""
    out = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(LOOP_PRIORITY))
            out.append(True)
        except PermissionError:
            out.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return out[0]


def _policy(tid: int) -> int:
    return os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)


def _running(runner: SimRunner) -> int:
    runner.start()
    deadline = time.monotonic() + 10
    while runner.priority_status == "not started" and time.monotonic() < deadline:
        time.sleep(0.01)
    tid = runner._thread.native_id if runner._thread is not None else None
    assert tid is not None
    return tid


def test_the_real_time_loop_runs_under_sched_fifo_and_its_threads_do_not():
    runner = SimRunner(ControlSession(Simulation("lift_bottle")), realtime=True)
    child_policy = []

    def start_a_thread():
        if not child_policy:
            child_policy.append(None)
            t = threading.Thread(target=lambda: child_policy.append(_policy(0)))
            t.start()
            t.join()

    runner.before_tick.append(start_a_thread)
    try:
        tid = _running(runner)
        time.sleep(0.3)
        if _fifo_permitted():
            assert runner.priority_status == f"SCHED_FIFO {LOOP_PRIORITY}"
            assert _policy(tid) == os.SCHED_FIFO
        else:
            assert runner.priority_status.startswith(f"normal priority (SCHED_FIFO {LOOP_PRIORITY} not permitted")
            assert _policy(tid) == os.SCHED_OTHER
        assert child_policy[1:] == [os.SCHED_OTHER]
        assert runner.ticks_run > 50 and runner.error is None
    finally:
        runner.stop()


def test_a_loop_that_cannot_keep_up_drops_its_real_time_priority():
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here (nothing to drop)")
    runner = SimRunner(ControlSession(Simulation("lift_bottle")), realtime=True)

    def slow_tick():  # 3 ms of work in a 2 ms period: the loop never sleeps
        end = time.perf_counter() + 0.003
        while time.perf_counter() < end:
            pass

    runner.before_tick.append(slow_tick)
    try:
        tid = _running(runner)
        deadline = time.monotonic() + 10
        while runner.priority_status.startswith("SCHED_FIFO") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert runner.priority_status.startswith("normal priority (real-time priority dropped: ")
        assert _policy(tid) == os.SCHED_OTHER
    finally:
        runner.stop()


def test_a_loop_not_paced_to_the_wall_clock_keeps_the_default_policy():
    runner = SimRunner(ControlSession(Simulation("lift_bottle")), realtime=False)
    try:
        tid = _running(runner)
        assert runner.priority_status == "normal priority (real-time priority off)"
        assert _policy(tid) == os.SCHED_OTHER
    finally:
        runner.stop()
