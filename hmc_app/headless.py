"""Running without a screen.

Off-screen rendering for the head camera: MuJoCo picks its OpenGL back-end when it is first
imported, so a program that renders on a machine without a display must choose before
then. `use_egl_without_display()` chooses EGL there, unless the user already chose
(``MUJOCO_GL``); `hmc` and the examples call it before importing the simulator.

The page in a headless browser: `CHROMIUM` and `CHROMIUM_ARGS` are how the browser tests
and the screenshot tool start Debian's Chromium: headless, with WebGL in software
(SwiftShader), and without the background connections a closed network refuses."""

from __future__ import annotations

import os
import sys

__all__ = ["use_egl_without_display", "CHROMIUM", "CHROMIUM_ARGS"]

#: Debian's Chromium, which Playwright drives (its own browser download is not used).
CHROMIUM = "/usr/bin/chromium"
#: Its launch flags: headless, software WebGL, no sandbox (root in a container), and none of
#: the background traffic (updates, sync, QUIC) that a closed network refuses.
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)


def use_egl_without_display() -> None:
    """Set ``MUJOCO_GL=egl`` on Linux when there is no X or Wayland display and the user has
    not set it. Call it before MuJoCo is imported."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
