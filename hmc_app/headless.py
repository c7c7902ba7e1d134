"""Off-screen rendering for the head camera: MuJoCo picks its OpenGL back-end when it is
first imported, so a program that renders on a machine without a display must choose
before then. `use_egl_without_display()` chooses EGL there, unless the user already chose
(``MUJOCO_GL``); `hmc` and the examples call it before importing the simulator."""

from __future__ import annotations

import os
import sys

__all__ = ["use_egl_without_display"]


def use_egl_without_display() -> None:
    """Set ``MUJOCO_GL=egl`` on Linux when there is no X or Wayland display and the user has
    not set it. Call it before MuJoCo is imported."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
