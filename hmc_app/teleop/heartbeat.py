"""Which tab drives the robot, and whether it still answers: the page's heartbeat.

The websocket's own keep-alive cannot tell a stalled tab: the browser's network stack
answers its pings, a page with frozen JavaScript included, and viser gives up on a dead
connection only after 40 s. So the server asks every connected tab, every
`HEARTBEAT_PERIOD` (0.2 s), for its localStorage key through viser's
`ClientHandle.local_storage.get_item` (a `LocalStorageGetItemRequestMessage` answered by a
`LocalStorageGetItemResponseMessage`). The page answers from its message handler, which
applies the server's messages in order, once per rendered frame (at once while the tab
is hidden): an answer means the page's JavaScript runs, its connection carries messages
both ways, and it has applied every scene and GUI update sent before the request. The
cost is two messages of a few dozen bytes per tab per period; nothing extra is
rendered. Other round trips in viser 1.1.1, looked at and not used: `get_render` (a full
extra render of the scene and a canvas resize per beat, and the page stops handling
messages until it is done); GUI values (the page does not echo a value the server sets);
the camera (the page sends it only when it moves).

The controlling tab: the one whose input came last (a gizmo drag or any dashboard widget;
the page has no control lock, the last change wins). A tab that connects while no tab is
in control, or while the controlling tab does not answer, takes control. Commands flow
only while the controlling tab answers: after `stale_after` (1 s) without an answer the
operator loop stops sending, and the controller's watchdog puts the arms in damping 0.5 s
later, as when the last tab closes. Control resumes when that tab answers again or another
tab takes control with any input (or by connecting); the gizmos are snapped to the hands
first (`TeleopEngine.page_tick`), so the robot resumes from where it is. When the
controlling tab closes, no tab is in control until another tab sends an input or a new
tab connects. A tab drives only once it has answered at least once (its page is loaded).

A page that renders fewer than about one frame a second (software rendering on a loaded
machine) answers too slowly and counts as stalled; `stale_after` is a `TeleopApp` argument.

The page's report: each tab is asked for its own key (`page_key`, one per client id, since
localStorage is shared by every tab of the origin), which the page script
`web_assets/heartbeat.js` (sent by the app through `hmc_app.teleop.web_assets`) keeps current
with the animation frames the tab has drawn and whether it is shown (`PageReport`). The link
turns the frame counts into the page's frame rate [frames/s] over at least `FPS_WINDOW`; the
status line shows it, and a hidden tab. Without the script the key reads as unset: the
answer still counts, with no report.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = [
    "ControlLink",
    "LinkStatus",
    "PageReport",
    "run_heartbeat",
    "page_key",
    "page_script_config",
    "HEARTBEAT_PERIOD",
    "STALE_AFTER",
    "HEARTBEAT_KEY",
    "FPS_WINDOW",
]

#: Seconds between heartbeat requests to each tab.
HEARTBEAT_PERIOD = 0.2
#: Seconds without an answer after which the controlling tab counts as stalled.
STALE_AFTER = 1.0
#: The stem of the localStorage keys the heartbeat reads (`page_key`); the page script
#: writes them, the server never does.
HEARTBEAT_KEY = "hmc-teleop-heartbeat"
#: Seconds of answers over which the page's frame rate is measured.
FPS_WINDOW = 1.0
#: The prefix viser's client puts before a key of its `local_storage` API (viser 1.1.1):
#: the page script writes the full key.
_VISER_STORAGE_PREFIX = "viser-user:"
#: Least milliseconds between two writes of the page's report (twice the request rate).
_PAGE_WRITE_PERIOD_MS = 1e3 * HEARTBEAT_PERIOD / 2
#: Seconds one request may stay unanswered before the next is sent (the answer still
#: counts whenever it comes, through the next request).
_REQUEST_TIMEOUT = 2.0


def page_key(client_id: int) -> str:
    """The heartbeat's key for tab `client_id`, as viser's `local_storage` API names it."""
    return f"{HEARTBEAT_KEY}/{int(client_id)}"


def page_script_config(client_id: int) -> dict[str, object]:
    """The config object `web_assets/heartbeat.js` is called with in tab `client_id`."""
    return {"key": _VISER_STORAGE_PREFIX + page_key(client_id), "writePeriodMs": _PAGE_WRITE_PERIOD_MS}


@dataclass(frozen=True)
class PageReport:
    """What a tab's page script reports with its heartbeat answer. frames: animation frames
    the tab has drawn since it loaded; visible: the tab is shown (not a background tab or
    a minimised window)."""

    frames: int
    visible: bool

    @classmethod
    def parse(cls, value: str | None) -> PageReport | None:
        """The report in a heartbeat answer's value; None for no report (no page script,
        storage blocked) or a value that is not one."""
        if value is None:
            return None
        try:
            data = json.loads(value)
        except ValueError:
            return None
        frames = data.get("frames") if isinstance(data, dict) else None
        visible = data.get("visible") if isinstance(data, dict) else None
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0 or not isinstance(visible, bool):
            return None
        return cls(frames, visible)


@dataclass(frozen=True)
class LinkStatus:
    """driving: commands may flow (a tab in control, answering); controller: the tab in
    control (viser client id) or None; silent_for: seconds since its last answer (None
    before the first); rtt: its last heartbeat round trip [s] (None before the first);
    tabs: connected tabs; page_fps: the frames per second its page draws (None until its
    page script has reported over `FPS_WINDOW`); page_visible: whether that tab is shown
    (None without a report)."""

    driving: bool
    controller: int | None
    silent_for: float | None
    rtt: float | None
    tabs: int
    page_fps: float | None = None
    page_visible: bool | None = None

    def text(self) -> str:
        """One line for the status panel."""
        if self.controller is None:
            return "no tab in control" if self.tabs else "no tab connected"
        if self.rtt is None:
            return f"tab {self.controller} in control, waiting for its first heartbeat"
        page = "" if self.page_fps is None else f", page {self.page_fps:.0f} fps"
        hidden = ", tab hidden" if self.page_visible is False else ""
        return f"tab {self.controller} in control (heartbeat {1e3 * self.rtt:.0f} ms{page}{hidden})"

    def warning(self, stale_after: float) -> str | None:
        """A warning line when the robot is not driven although a tab is open, else None."""
        if self.driving or not self.tabs:
            return None
        if self.controller is None:
            return (
                "⚠️ no tab in control (the controlling tab closed): commands stopped; any input in a tab takes control"
            )
        if self.silent_for is None:
            return None  # a page still loading: not a fault
        return (
            f"⚠️ tab {self.controller} in control has not answered for {self.silent_for:.1f} s "
            f"(stalled: more than {stale_after:.1f} s): commands stopped, the arms go to damping; it resumes "
            f"when the tab answers again, or another tab takes control with any input"
        )


class ControlLink:
    """The controlling tab and the heartbeat answers of every tab (thread-safe).

    `clock`: seconds (monotonic); tests pass the simulated time instead. Every method
    takes an optional `now` (default: `clock()`)."""

    def __init__(self, *, stale_after: float = STALE_AFTER, clock: Callable[[], float] = time.monotonic) -> None:
        if not stale_after > 0:
            raise ValueError("stale_after must be > 0 s")
        self.stale_after = float(stale_after)
        self.clock = clock
        self._lock = threading.Lock()
        self._tabs: dict[int, dict] = {}  # client id -> {"answer": time or None, "rtt": s or None}
        self._controller: int | None = None

    def _now(self, now: float | None) -> float:
        return self.clock() if now is None else float(now)

    def _live(self, cid: int | None, now: float) -> bool:
        tab = None if cid is None else self._tabs.get(cid)
        return tab is not None and tab["answer"] is not None and now - tab["answer"] <= self.stale_after

    # -- events -------------------------------------------------------------------------------
    def connect(self, client_id: int, now: float | None = None) -> None:
        """A tab connected; it takes control if none is in control or the one in control
        does not answer."""
        now = self._now(now)
        with self._lock:
            self._tabs[client_id] = {"answer": None, "rtt": None, "page": None, "fps": None, "fps_from": None}
            if self._controller is None or not self._live(self._controller, now):
                self._controller = client_id

    def disconnect(self, client_id: int) -> None:
        with self._lock:
            self._tabs.pop(client_id, None)
            if self._controller == client_id:
                self._controller = None

    def answered(
        self, client_id: int, rtt: float | None = None, now: float | None = None, *, page: PageReport | None = None
    ) -> None:
        """A heartbeat answer from `client_id` (round trip `rtt` [s]), with its page's report
        if it has one. The page's frame rate is the frames drawn between the first report of
        a window and the first one `FPS_WINDOW` or more later, over that time."""
        now = self._now(now)
        with self._lock:
            tab = self._tabs.get(client_id)
            if tab is None:
                return
            tab["answer"] = now
            tab["rtt"] = None if rtt is None else float(rtt)
            tab["page"] = page
            if page is None:
                tab["fps"] = tab["fps_from"] = None
                return
            start = tab["fps_from"]
            if start is None or page.frames < start[1]:  # first report, or a reloaded page
                tab["fps"], tab["fps_from"] = None, (now, page.frames)
            elif now - start[0] >= FPS_WINDOW:
                tab["fps"], tab["fps_from"] = (page.frames - start[1]) / (now - start[0]), (now, page.frames)

    def input(self, client_id: int | None) -> None:
        """An operator input (gizmo or dashboard) from `client_id`: that tab takes control.
        None (a value the server set itself) changes nothing."""
        if client_id is None:
            return
        with self._lock:
            if client_id in self._tabs:
                self._controller = client_id

    # -- state --------------------------------------------------------------------------------
    @property
    def controller(self) -> int | None:
        with self._lock:
            return self._controller

    def status(self, now: float | None = None) -> LinkStatus:
        now = self._now(now)
        with self._lock:
            cid = self._controller
            tab = None if cid is None else self._tabs.get(cid)
            answer = None if tab is None else tab["answer"]
            page = None if tab is None else tab["page"]
            return LinkStatus(
                self._live(cid, now),
                cid,
                None if answer is None else now - answer,
                None if tab is None else tab["rtt"],
                len(self._tabs),
                page_fps=None if tab is None else tab["fps"],
                page_visible=None if page is None else page.visible,
            )

    def driving(self, now: float | None = None) -> bool:
        return self.status(now).driving


def run_heartbeat(
    client, link: ControlLink, stop: threading.Event, connected: Callable[[], bool], *, period: float = HEARTBEAT_PERIOD
) -> None:
    """Ask `client` (a viser `ClientHandle`) for its heartbeat key (`page_key`) every
    `period` seconds and report each answer, with the page's report in it, to `link`, until
    `stop` is set or `connected()` turns false. Runs on its own thread, one per tab: a tab
    that does not answer blocks only its own."""
    cid = client.client_id
    key = page_key(cid)
    while not stop.is_set() and connected():
        t0 = time.perf_counter()
        value = None
        try:
            value = client.local_storage.get_item(key, timeout=_REQUEST_TIMEOUT)
        except TimeoutError:
            continue  # no answer: the link ages it; ask again
        except RuntimeError:
            if not connected():
                break
            # The page answered, with an error (its browser blocks localStorage): still an answer.
        rtt = time.perf_counter() - t0
        link.answered(cid, rtt, page=PageReport.parse(value))
        stop.wait(max(0.0, period - rtt))
