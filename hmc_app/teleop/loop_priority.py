"""Real-time scheduling of the simulation loop's thread (Linux ``SCHED_FIFO``).

The page's loop shares the machine with its own operator and render threads, the head
camera's renderer process, the recording's writer process and a browser. Under the
default time-sharing policy a burst of that work delays a tick by a scheduler slice
(several milliseconds): more than the 2 ms budget. A ``SCHED_FIFO`` thread runs whenever
it is runnable, ahead of every time-shared thread, so a tick never waits for a core (it
may still wait for the interpreter lock another thread holds). This is what robot control
stacks do on a real robot (a real-time priority for the control thread, from the user's
``rtprio`` limit).

Safety: a FIFO thread that never sleeps starves time-shared threads on its core (Linux
keeps 5 % for them by default). The loop sleeps between ticks while it keeps up; if it runs
`BEHIND_TICKS` ticks in a row without sleeping (the ticks cost more than 2 ms), it drops
back to the default policy for good and says why.

Without the permission (no ``CAP_SYS_NICE`` and an ``rtprio`` limit below the priority)
or off Linux the loop runs at the default policy, and `status` says so.
"""

from __future__ import annotations

import os

__all__ = ["LOOP_PRIORITY", "BEHIND_TICKS", "raise_loop_priority", "drop_loop_priority"]

#: The loop thread's SCHED_FIFO priority (1-99): below 50, where a real-time kernel runs
#: its threaded interrupt handlers, so the machine's own I/O still comes first.
LOOP_PRIORITY = 40
#: Ticks in a row without a sleep after which the loop leaves SCHED_FIFO (0.5 s at 500 Hz).
BEHIND_TICKS = 250


def raise_loop_priority(priority: int) -> tuple[bool, str]:
    """Put the calling thread under ``SCHED_FIFO`` at `priority` (0: leave it as it is).
    Returns (raised, a one-line status for the page and the benches)."""
    if priority <= 0:
        return False, "normal priority (real-time priority off)"
    if not hasattr(os, "sched_setscheduler"):
        return False, "normal priority (no SCHED_FIFO on this system)"
    try:
        # Reset on fork: threads and processes the loop starts (a recording's writer) do not
        # inherit the priority.
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(int(priority)))
    except PermissionError:
        return False, (
            f"normal priority (SCHED_FIFO {priority} not permitted: give the user an rtprio limit "
            f"of {priority} or more, or CAP_SYS_NICE)"
        )
    except OSError as exc:
        return False, f"normal priority (SCHED_FIFO {priority}: {exc.strerror})"
    return True, f"SCHED_FIFO {priority}"


def drop_loop_priority(why: str) -> str:
    """Put the calling thread back under the default policy; the new status line."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        return f"SCHED_FIFO kept, could not drop it ({exc.strerror}) after: {why}"
    return f"normal priority (real-time priority dropped: {why})"
