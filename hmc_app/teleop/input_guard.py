"""What the page accepts from a tab's input, whatever the tab sends.

A browser tab normally sends values within each widget's range, but the websocket takes
anything: a non-finite or non-numeric value for a slider, a number outside its range, a
dropdown entry that is not one of its options. `checked_input` decides, for one input,
whether its new value is taken as it is ("ok"), brought into the widget's range
("clamped"), or refused in favour of the last good value ("refused"); the dashboard
writes the decision back into the widget, so every tab shows what is in force.
"""

from __future__ import annotations

import math
from typing import Any, Literal

__all__ = ["checked_input", "Verdict"]

Verdict = Literal["ok", "clamped", "refused"]


def checked_input(
    value: Any, last: Any, *, lo: float | None = None, hi: float | None = None, options=None
) -> tuple[Any, Verdict]:
    """(the value to keep, the verdict) for an input whose last good value is `last`;
    lo/hi: a numeric widget's range (None: open); options: a dropdown's entries."""
    if options is not None:
        return (value, "ok") if value in tuple(options) else (last, "refused")
    if isinstance(last, bool) or not isinstance(last, int | float):
        return value, "ok"
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return last, "refused"
    clamped = value
    if lo is not None and clamped < lo:
        clamped = type(last)(lo)
    if hi is not None and clamped > hi:
        clamped = type(last)(hi)
    return (clamped, "ok") if clamped == value else (clamped, "clamped")
