"""The browser teleoperation page (viser): scene view, gizmos + IK, operator dashboard, plots.

`TeleopEngine` is the headless core (simulation thread, IK, operator state -> commands);
`TeleopApp` serves the page on top of it. See `hmc_app.teleop.app` for the threads and for
who controls what when several tabs are open.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__all__ = ["TeleopEngine", "OperatorState", "OPERATOR_RATE", "FORCE_AXES", "MODES"]

if TYPE_CHECKING:
    from hmc_app.teleop.engine import OPERATOR_RATE, TeleopEngine
    from hmc_app.teleop.operator_state import FORCE_AXES, MODES, OperatorState

# Names are imported on first use, so that a light submodule (`hmc_app.teleop.heartbeat`,
# which `hmc --help` reads its default from) does not load mink, viser and the simulator.
_WHERE = {
    "TeleopEngine": "engine",
    "OPERATOR_RATE": "engine",
    "OperatorState": "operator_state",
    "FORCE_AXES": "operator_state",
    "MODES": "operator_state",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"hmc_app.teleop.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'hmc_app.teleop' has no attribute {name!r}")
