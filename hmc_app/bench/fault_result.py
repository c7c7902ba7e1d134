"""What one injected fault of `hmc bench faults` came to, and the checks every area shares.

* `FaultResult`: one row of the campaign's table.
* `MotorWatch`: a `ControlSession` listener that checks the torque promise on every tick:
  every motor command finite, the torque it makes within each motor's peak torque, and the
  controller's output torque changing by at most the rate limit per tick
  (|tau_k - tau_(k-1)| <= torque_rate_limit * control_dt, 2 N m per 2 ms tick).
* `file_fault`: a broken file is made, loaded, and must give a one-line `HmcError` with the
  file unchanged (SHA-256 of its bytes before and after).
"""

from __future__ import annotations

import hashlib
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FaultResult", "MotorWatch", "file_fault", "digest"]


@dataclass(frozen=True)
class FaultResult:
    """area; fault: what was injected; injections: how many times; outcome: what happened
    (counts per outcome kind); ok: the promise held every time; data_lost: what was lost."""

    area: str
    fault: str
    injections: int
    outcome: str
    ok: bool
    data_lost: str = "nothing"


class MotorWatch:
    """Checks every tick's motor command (`check`, a session listener); `violations` says
    what broke the torque promise, first to last."""

    def __init__(self, session) -> None:
        from hmc_app.robot.g1_constants import UPPER_BODY_JOINTS, torque_limits

        self.joints = UPPER_BODY_JOINTS
        self.limits = torque_limits(UPPER_BODY_JOINTS)
        self.step = session.controller.config.torque_rate_limit * session.sim.control_dt
        self.last: np.ndarray | None = None
        self.violations: list[str] = []

    def check(self, rec) -> None:
        m, st = rec.motor, rec.state
        parts = (m.q_d, m.dq_d, m.kp, m.kd, m.tau_ff)
        if not all(np.isfinite(p).all() for p in parts):
            self.violations.append("non-finite motor command")
            return
        tau = m.tau_ff + m.kp * (m.q_d - st.q) + m.kd * (m.dq_d - st.dq)
        over = np.abs(tau) - (self.limits * (1 + 1e-9) + 1e-9)
        if (over > 0).any():
            j = int(np.argmax(over))
            self.violations.append(
                f"torque over the limit ({abs(tau[j]):.1f} N m on {self.joints[j]}, limit {self.limits[j]:g}, {rec.mode})"
            )
        if self.last is not None and np.abs(m.tau_ff - self.last).max() > self.step * (1 + 1e-6) + 1e-9:
            self.violations.append(f"torque step {np.abs(m.tau_ff - self.last).max():.2f} N m in one tick")
        self.last = m.tau_ff.copy()


def digest(path: Path) -> str:
    """SHA-256 over the names and bytes of a file, or of every file under a folder."""
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if p.is_file():
            h.update(p.name.encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def file_fault(
    name: str, make: Callable[[Path], Path], load: Callable[[Path], object], repeats: int, *, area: str = "files"
) -> FaultResult:
    """`make` a broken file in a fresh folder, `load` it: the promise is a one-line
    `HmcError` and the file untouched."""
    from hmc_app.errors import HmcError

    outcomes = []
    ok = True
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            target = make(Path(tmp))
            before = digest(target)
            try:
                load(target)
                outcomes.append("loaded without an error")
                ok = False
            except HmcError as exc:
                text = str(exc).replace(tmp, "TMP")
                if "\n" in text:
                    ok = False
                outcomes.append(text)
            except Exception as exc:  # an untyped error: a traceback for a user
                outcomes.append(f"{type(exc).__name__}: {exc}".replace(tmp, "TMP"))
                ok = False
            if digest(target) != before:
                ok = False
                outcomes.append("the file changed")
    first = outcomes[0] if outcomes else "-"
    return FaultResult(area, name, repeats, f"one-line error: {first[:110]}" if ok else first[:150], ok)
