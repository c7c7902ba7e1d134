"""Live plots of the last 10 s (viser's uPlot): blend weights, palm forces, stiffness.

`Plots.sample(record)` is called by the render thread (about 20 Hz) with the latest
`TickRecord`; it appends to fixed-size ring buffers and pushes the window to the charts at
`push_rate`. Nothing here runs on the 500 Hz loop. Forces: the magnitude of the
estimated environment force on each palm and, beside it, the simulator's true contact
force (ground truth). Stiffness: the commanded translational Cartesian stiffness per hand
[N/m] and the joint stiffness of the shoulder pitch per arm [N m/rad].
"""

from __future__ import annotations

import time

import numpy as np
import viser
import viser.uplot

from hmc_app.control import EXPERTS
from hmc_app.session import TickRecord

__all__ = ["Plots", "WINDOW_S"]

WINDOW_S = 10.0
_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")


def _series(labels: tuple[str, ...], colors: tuple[str, ...], dash: tuple[bool, ...] | None = None):
    out = [viser.uplot.Series(label="t [s]")]
    for i, (lab, col) in enumerate(zip(labels, colors)):
        s = viser.uplot.Series(label=lab, stroke=col, width=2)
        if dash is not None and dash[i]:
            s["dash"] = (6, 4)
        out.append(s)
    return tuple(out)


class Plots:
    """Three uPlot charts in the current GUI container of `server`."""

    def __init__(self, server: viser.ViserServer, *, capacity: int = 400, push_rate: float = 5.0) -> None:
        self.capacity = capacity
        self.push_period = 1.0 / push_rate
        self._last_push = 0.0
        self.t = np.zeros(0)
        self.buffers = {"weights": np.zeros((0, 4)), "forces": np.zeros((0, 4)), "stiffness": np.zeros((0, 4))}
        empty4 = (np.zeros(1),) + tuple(np.zeros(1) for _ in range(4))
        seconds = {"x": viser.uplot.Scale(time=False)}  # simulated seconds, not uPlot's default dates
        self.weights = server.gui.add_uplot(
            empty4,
            _series(EXPERTS, _COLORS),
            title="blend weights",
            aspect=1.8,
            scales={**seconds, "y": viser.uplot.Scale(auto=False, range=(0.0, 1.0))},
        )
        self.forces = server.gui.add_uplot(
            empty4,
            _series(
                ("left est [N]", "right est [N]", "left true [N]", "right true [N]"),
                ("#ff7f0e", "#d62728", "#2ca02c", "#17becf"),
                (False, False, True, True),
            ),
            title="palm forces",
            aspect=1.8,
            scales=seconds,
        )
        self.stiffness = server.gui.add_uplot(
            empty4,
            _series(("left Kx [N/m]", "right Kx [N/m]", "left Kq x10", "right Kq x10"), _COLORS),
            title="stiffness",
            aspect=1.8,
            scales=seconds,
        )

    def sample(self, rec: TickRecord) -> None:
        t = float(rec.state.time)
        if len(self.t) and t <= self.t[-1]:
            if t < self.t[-1] - 1.0:  # the scene was reset: start over
                self.t = np.zeros(0)
                self.buffers = {k: np.zeros((0, 4)) for k in self.buffers}
            else:
                return
        w = np.asarray(rec.weights, dtype=float)
        est = np.linalg.norm(rec.palm_wrench_estimate[:, :3], axis=1)
        true = np.linalg.norm(rec.palm_force_truth, axis=1)
        if rec.command is not None:
            p = rec.command.profiles
            k = [
                p.cartesian_impedance.stiffness[0, 0],
                p.cartesian_impedance.stiffness[1, 0],
                10 * p.joint_impedance.stiffness[3],
                10 * p.joint_impedance.stiffness[10],
            ]
        else:
            k = [np.nan] * 4
        rows = {"weights": w, "forces": np.concatenate([est, true]), "stiffness": np.asarray(k, dtype=float)}
        self.t = np.append(self.t, t)
        for key, row in rows.items():
            self.buffers[key] = np.vstack([self.buffers[key], row[None]])
        keep = self.t >= t - WINDOW_S
        if len(self.t) > self.capacity:
            keep[: len(self.t) - self.capacity] = False
        self.t = self.t[keep]
        for key in self.buffers:
            self.buffers[key] = self.buffers[key][keep]
        now = time.perf_counter()
        if now - self._last_push >= self.push_period and len(self.t) >= 2:
            self._last_push = now
            self.push()

    def push(self) -> None:
        x = self.t - self.t[-1]
        for handle, key in ((self.weights, "weights"), (self.forces, "forces"), (self.stiffness, "stiffness")):
            b = self.buffers[key]
            handle.data = (x,) + tuple(np.ascontiguousarray(b[:, i]) for i in range(b.shape[1]))
