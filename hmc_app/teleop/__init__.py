"""The browser teleoperation page (viser): scene view, gizmos + IK, operator dashboard, plots.

`TeleopEngine` is the headless core (simulation thread, IK, operator state -> commands);
`TeleopApp` serves the page on top of it. See `hmc_app.teleop.app` for the threads and for
who controls what when several tabs are open.
"""

from hmc_app.teleop.engine import OPERATOR_RATE, TeleopEngine
from hmc_app.teleop.operator_state import FORCE_AXES, MODES, OperatorState

__all__ = ["TeleopEngine", "OperatorState", "OPERATOR_RATE", "FORCE_AXES", "MODES"]
