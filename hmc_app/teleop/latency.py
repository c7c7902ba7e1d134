"""Where the time of a hand move goes, measured on the page.

A trace starts at a hand-target change (a gizmo event, `TeleopEngine.set_hand_target`) and
records, as wall-clock delays from it [s]:

* ``ik``: the operator tick's IK solve for it done;
* ``command``: its `OperatorCommand` handed to the control session;
* ``torque``: the first control tick running that command (the controller's torques for it
  sent to the motors);
* ``on_screen``: the first scene update the server sends in which the palm has moved 1 mm
  toward the new target (what the browser is sent; its own drawing time is not seen here).

One trace is open at a time; a change while one is open joins it. The latest `KEEP` traces
are kept, and `medians` gives each stage's median [ms] for the status panel and
`hmc bench teleop`.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

__all__ = ["LatencyTrace", "STAGES", "KEEP", "MOVED"]

#: The stages, in pipeline order.
STAGES = ("ik", "command", "torque", "on_screen")
#: Traces kept.
KEEP = 50
#: Palm motion toward the target that counts as visible [m].
MOVED = 0.001
#: A trace whose palm never moves (a target the robot cannot reach) is dropped after this [s].
GIVE_UP = 2.0


class LatencyTrace:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._open: dict | None = None
        self.done: deque[dict[str, float]] = deque(maxlen=KEEP)

    def input(self, hand: int, target, palm) -> None:
        """A hand target changed to `target` (world) with that palm at `palm` (world)."""
        with self._lock:
            now = time.perf_counter()
            if self._open is not None and now - self._open["t0"] < GIVE_UP:
                return
            direction = np.asarray(target, dtype=float) - np.asarray(palm, dtype=float)
            norm = float(np.linalg.norm(direction))
            if norm < 2 * MOVED:
                self._open = None
                return
            self._open = {"t0": now, "hand": hand, "palm": np.asarray(palm, float), "dir": direction / norm}

    def _mark(self, stage: str) -> dict | None:
        t = self._open
        if t is not None and stage not in t:
            t[stage] = time.perf_counter() - t["t0"]
        return t

    def ik_done(self) -> None:
        with self._lock:
            self._mark("ik")

    def commanded(self, cmd) -> None:
        with self._lock:
            t = self._open
            if t is not None and "ik" in t and "command" not in t:
                self._mark("command")
                t["cmd"] = cmd

    def ticked(self, rec) -> None:
        """A control tick ran (the session's listener, on the simulation thread)."""
        t = self._open
        if t is None or "cmd" not in t or "torque" in t:
            return
        if rec.command is t["cmd"]:
            with self._lock:
                self._mark("torque")

    def scene_sent(self, snap) -> None:
        """The render loop sent a scene update of `snap` (a `SceneSnapshot`)."""
        with self._lock:
            t = self._open
            if t is None:
                return
            if time.perf_counter() - t["t0"] > GIVE_UP:
                self._open = None
                return
            if "torque" not in t:
                return
            moved = float((snap.palm_pos[t["hand"]] - t["palm"]) @ t["dir"])
            if moved >= MOVED:
                self._mark("on_screen")
                self.done.append({s: float(t[s]) for s in STAGES})
                self._open = None

    def medians(self) -> dict[str, float] | None:
        """Median delay [ms] of each stage over the kept traces (None: none yet)."""
        with self._lock:
            done = list(self.done)
        if not done:
            return None
        return {s: 1e3 * float(np.median([d[s] for d in done])) for s in STAGES}

    def text(self) -> str:
        m = self.medians()
        if m is None:
            return "latency: move a hand to measure"
        return (
            f"latency (median of {len(self.done)} moves): IK {m['ik']:.0f} ms, command {m['command']:.0f} ms, "
            f"torque {m['torque']:.0f} ms, on screen {m['on_screen']:.0f} ms"
        )
