"""An operator's hand in a real browser tab: finding and dragging a hand gizmo on screen.

Used by the browser tests, the soak (`hmc bench soak`) and the campaign's browser faults.
The tab is a Playwright page (sync API) on Debian's Chromium (`hmc_app.headless`); this
module does not import Playwright itself, it only calls the page it is given.

A gizmo's arrow is found on screen by projecting it through the tab's own camera as the
server knows it (viser's OpenCV convention: +z forward, +y down, a vertical field of view
`fov` [rad] spanning the canvas's height), so no pixel position is hard-coded:
``u = cx + f x / z``, ``v = cy + f y / z`` with ``f = h / (2 tan(fov / 2))``.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = [
    "browser_missing",
    "sync_playwright_for",
    "project",
    "wait_for",
    "drag_hand_arrow",
    "tab_client",
    "open_tab",
    "launch_browser",
    "GIZMO_ARROW",
    "BROWSER_NICE",
    "TAB_VIEWPORT",
]

#: The hand gizmos' arrow length [m] (`hmc_app.teleop.gizmos`).
GIZMO_ARROW = 0.18
#: The niceness the measuring browser runs at: a software-rendered (SwiftShader) tab can
#: take every core of a small machine, which an operator's browser on its own machine
#: does not take from the app; at 19 it gets what the app's threads leave.
BROWSER_NICE = 19
#: The measuring tab's viewport (width, height) [px]: a laptop-sized window with the
#: dashboard beside the 3-D view; a software-rendered canvas costs in proportion to its pixels.
TAB_VIEWPORT = (960, 600)


def browser_missing() -> str | None:
    """Why a real browser tab cannot be driven here (a line saying what to install), or
    None when Playwright and Debian's Chromium are both there."""
    import importlib.util
    import os

    from hmc_app.headless import CHROMIUM

    if importlib.util.find_spec("playwright") is None:
        return "playwright is not installed: pip install -e '.[test]'"
    if not os.path.exists(CHROMIUM):
        return f"{CHROMIUM} not found: apt-get install chromium"
    return None


def sync_playwright_for(what: str):
    """Playwright's sync API, for `what` (said in the error): `ConfigError` with the line of
    `browser_missing` when it cannot run here."""
    from hmc_app.errors import ConfigError

    why = browser_missing()
    if why is not None:
        raise ConfigError(f"{what} drives the page in Chromium: {why}")
    from playwright.sync_api import sync_playwright

    return sync_playwright


def launch_browser(playwright, folder: str, *, nice: int = BROWSER_NICE):
    """Debian's Chromium (`hmc_app.headless`) launched through Playwright at niceness
    `nice`, by a small wrapper script written into `folder` (kept while it runs)."""
    import os
    import shlex
    import stat

    from hmc_app.headless import CHROMIUM, CHROMIUM_ARGS

    wrapper = os.path.join(folder, "chromium-nice")
    with open(wrapper, "w") as f:
        f.write(f'#!/bin/sh\nexec nice -n {int(nice)} {shlex.quote(CHROMIUM)} "$@"\n')
    os.chmod(wrapper, os.stat(wrapper).st_mode | stat.S_IXUSR)
    return playwright.chromium.launch(executable_path=wrapper, args=list(CHROMIUM_ARGS))


def wait_for(predicate, timeout: float = 15.0, period: float = 0.05) -> bool:
    """Poll `predicate` until it is true (True) or `timeout` [s] passes (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(period)
    return False


def project(camera, box, points: np.ndarray) -> np.ndarray:
    """(N, 2) page pixels of world points (N, 3) through a viser client's camera, on the
    canvas's bounding box (Playwright's dict: x, y, width, height)."""
    from hmc_app.geometry import quaternion_wxyz_to_matrix

    r = quaternion_wxyz_to_matrix(np.asarray(camera.wxyz))
    pc = (np.atleast_2d(points) - np.asarray(camera.position)) @ r  # camera frame
    f = 0.5 * box["height"] / np.tan(0.5 * float(camera.fov))
    return np.stack(
        [
            box["x"] + 0.5 * box["width"] + f * pc[:, 0] / pc[:, 2],
            box["y"] + 0.5 * box["height"] + f * pc[:, 1] / pc[:, 2],
        ],
        axis=1,
    )


def tab_client(app, known: set[int] | None = None, timeout: float = 30.0):
    """The viser client of a tab: the only one, or the one whose id is not in `known`,
    once it has reported its camera."""
    client = None

    def found() -> bool:
        nonlocal client
        clients = app.server.get_clients()
        fresh = [c for cid, c in clients.items() if known is None or cid not in known]
        client = fresh[-1] if fresh else None
        return client is not None and client.camera.update_timestamp > 0

    if not wait_for(found, timeout) or client is None:
        raise AssertionError("the tab never connected or never reported its camera")
    return client


def open_tab(app, page, known: set[int] | None = None):
    """Load the app's page in `page` (a Playwright page), wait for its canvas, and return
    its viser client (`tab_client`: the one not in `known`)."""
    page.goto(app.url, wait_until="domcontentloaded", timeout=60_000)
    page.wait_for_selector("canvas", timeout=60_000)
    return tab_client(app, known=known, timeout=60)


def drag_hand_arrow(
    app, page, *, client=None, hand: int = 1, release: bool = True, pixels: float = 60.0
) -> tuple[np.ndarray, float]:
    """Press on the hand gizmo's arrow that looks longest on screen, drag `pixels` along it
    in ten mouse moves and (if `release`) let go, retrying as a hand would: each try finds
    the arrow again from the gizmo's pose then (a grab that takes over from a policy snaps
    the gizmo to the palm), presses at another point along it and waits longer for the
    hover. Returns the arrow's world axis and how far [m] the gizmo moved along it in the
    try that moved it (more than 1 cm, else AssertionError). With ``release=False`` the
    button stays down: the drag is still going on."""
    from hmc_app.geometry import quaternion_wxyz_to_matrix

    client = client or tab_client(app)
    assert client is not None
    handle = app.gizmos.hands[hand]
    box = page.locator("canvas").first.bounding_box(timeout=60_000)
    assert box is not None
    tried = []
    for frac, hover in ((0.75, 0.3), (0.6, 0.6), (0.9, 1.0), (0.5, 1.5)):  # along the arrow's pickable length
        origin = np.array(handle.position)
        axes = quaternion_wxyz_to_matrix(np.asarray(handle.wxyz)).T  # rows: the gizmo's x, y, z in the world
        tips = [project(client.camera, box, np.stack([origin, origin + GIZMO_ARROW * a])) for a in axes]
        lengths = [float(np.linalg.norm(t[1] - t[0])) for t in tips]
        k = int(np.argmax(lengths))
        axis, ends = axes[k], tips[k]
        tried.append(f"arrow {k}, {lengths[k]:.0f} px")
        along = (ends[1] - ends[0]) / lengths[k]
        start = ends[0] + frac * (ends[1] - ends[0])
        page.mouse.move(*start)
        time.sleep(hover)  # a page drawing a frame a second sees the hover before the press
        page.mouse.down()
        for step in range(1, 11):
            page.mouse.move(*(start + along * pixels / 10 * step))
            time.sleep(0.05)
        if release:
            page.mouse.up()
        moved = wait_for(lambda o=origin, a=axis: (np.array(handle.position) - o) @ a > 0.01, 10)
        if not (release or moved):
            page.mouse.up()
        if moved:
            return axis, float((np.array(handle.position) - origin) @ axis)
    raise AssertionError(f"the drag did not move the gizmo (tried {'; '.join(tried)} on screen)")
