"""The page's faults in `hmc bench faults` (area "page"), injected into a served page.

* a raw websocket client (the bytes a browser sends) puts malformed and out-of-range values
  into every input of the page, floods a slider and sends bytes that are no message;
* `TABS` tabs connect at once, then half close and half are cut off;
* the operator thread stalls (its IK solve blocks for `STALL` seconds) while the page drives.

The promises: the server stays up and the simulation runs at real time; the operator state
stays finite and every input shows a value in its range; every motor command is finite,
within the torque limits and the rate limit; when commands stop for the watchdog's 0.5 s
the arms go to damping, and control resumes from where the hands are, not from targets
made before the stall.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np

from hmc_app.bench.fault_result import FaultResult, MotorWatch
from hmc_app.teleop.address import free_port

__all__ = ["page_faults", "browser_faults", "TABS", "STALL", "BROWSER_STALE_AFTER"]

#: Seconds the operator thread's IK solve blocks in the stall fault.
STALL = 1.5


def _bad_values(value) -> list:
    """What a malicious or broken client sends for an input holding `value`."""
    if isinstance(value, bool):
        return ["yes", 2, None, [True]]
    if isinstance(value, int | float):
        return ["garbage", float("nan"), float("inf"), 1e12, -1e12, None, [1, 2]]
    if isinstance(value, str):
        return ["x" * 100_000, 123, None, "../../etc/passwd", "\x00\n"]
    return ["garbage", None, 1e12]


def _operator_finite(engine) -> bool:
    op = engine.operator
    values = [v for v in vars(op).values() if isinstance(v, float | np.ndarray)]
    return all(np.isfinite(np.asarray(v, dtype=float)).all() for v in values)


#: Tabs that connect at once in the page's crowd fault.
TABS = 20


def page_faults(repeats: int) -> list[FaultResult]:
    """A raw websocket client (the bytes a browser sends) puts malformed and out-of-range
    values into every input of the page, sends bytes that are no message at all, and floods
    a slider; the server must stay up, the simulation running, the operator state finite
    and every motor command within its limits."""
    import asyncio
    import io
    import logging

    import msgspec
    import viser
    from websockets.asyncio.client import connect

    from hmc_app.teleop.app import TeleopApp

    port = free_port()
    app = TeleopApp("lift_bottle", port=port, drive_without_client=True)
    app.start()
    watch = MotorWatch(app.engine.session)
    app.engine.session.listeners.append(watch.check)
    inputs = [
        h for h in app.server.gui._gui_input_handle_from_uuid.values() if not getattr(h._impl, "is_button", False)
    ]
    sent = {"values": 0, "garbage": 0, "flood": 0}
    crowd: dict = {"peak": 0, "left": 0, "ticks": []}

    def message(uuid: str, value) -> bytes:
        return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    async def client() -> bool:
        url = f"ws://127.0.0.1:{port}"
        proto = [f"viser-v{viser.__version__}"]
        async with connect(url, subprotocols=proto, max_size=None) as ws:  # type: ignore[arg-type]
            drain = asyncio.create_task(_drain(ws))
            # A browser's first message, its camera, makes it a connected client whose
            # inputs reach the page's callbacks (viser ignores a client's inputs before).
            await ws.send(msgspec.msgpack.encode(_camera_message()))
            await asyncio.sleep(0.5)
            connected = bool(app.server.get_clients())
            for _ in range(repeats):
                for h in inputs:
                    for bad in _bad_values(h._impl.value):
                        await ws.send(message(h._impl.uuid, bad))
                        sent["values"] += 1
                await asyncio.sleep(0.5)
            slider = next(h for h in inputs if isinstance(h._impl.value, float))
            for k in range(500 * repeats):  # a client flooding updates
                await ws.send(message(slider._impl.uuid, float(k % 7)))
                sent["flood"] += 1
            await asyncio.sleep(0.5)
            drain.cancel()
        for _ in range(repeats):  # bytes that are no message: that connection ends, the server does not
            async with connect(url, subprotocols=proto) as ws:  # type: ignore[arg-type]
                await ws.send(b"\x00\x01 no message")
                sent["garbage"] += 1
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(ws.recv(), 2.0)
        for _ in range(repeats):  # many tabs at once, then all gone: half closing, half cut off
            tabs = [await connect(url, subprotocols=proto, max_size=None) for _ in range(TABS)]  # type: ignore[arg-type]
            drains = [asyncio.create_task(_drain(ws)) for ws in tabs]
            for ws in tabs:
                await ws.send(msgspec.msgpack.encode(_camera_message()))
            await asyncio.sleep(1.5)
            crowd["peak"] = max(crowd["peak"], len(app.server.get_clients()))
            for k, ws in enumerate(tabs):
                if k % 2:
                    ws.transport.abort()
                else:
                    with contextlib.suppress(Exception):
                        await ws.close()
            for d in drains:
                d.cancel()
            await asyncio.sleep(2.0)
            crowd["left"] = max(crowd["left"], len(app.server.get_clients()))
            crowd["ticks"].append(app.engine.session.last.tick if app.engine.session.last else -1)
        async with connect(url, subprotocols=proto) as ws:  # type: ignore[arg-type]
            return connected and ws.protocol.state.name == "OPEN"  # the inputs were heard; still serving

    quiet = logging.getLogger("websockets")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)
    try:
        # viser prints each refused value's traceback: not the campaign's output
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            alive = asyncio.run(client())
            time.sleep(1.0)
    finally:
        quiet.setLevel(level)
        e = app.engine
        running = e.runner.running and e.runner.error is None
        finite = _operator_finite(e)
        shown = _inputs_valid(inputs)
        app.stop()
    ok = alive and running and finite and not shown and not watch.violations
    what = (
        f"{len(inputs)} inputs: wrong types, NaN, ±inf, ±1e12, 100 kB text, paths; "
        f"{sent['flood']} slider updates at once; {sent['garbage']} undecodable messages"
    )
    outcome = (
        "server up, simulation running, operator state finite, every input showing a value in its range, "
        "motor commands within limits and rate"
        if ok
        else f"heard and up={alive} running={running} finite={finite} inputs wrong: {shown[:3]} "
        + "; ".join(watch.violations[:2])
    )
    ticks = crowd["ticks"]
    crowd_ok = (
        alive
        and running
        and not watch.violations
        and crowd["peak"] >= TABS
        and crowd["left"] == 0
        and all(b > a for a, b in zip(ticks, ticks[1:]))
    )
    crowd_outcome = (
        f"{crowd['peak']} clients at the peak, {crowd['left']} left after they went; server up, simulation running, "
        "motor commands within limits and rate"
        if crowd_ok
        else f"peak {crowd['peak']} left {crowd['left']} up={alive} running={running} "
        + "; ".join(watch.violations[:2])
    )
    return [
        FaultResult("page", what, sent["values"] + sent["flood"] + sent["garbage"], outcome, ok),
        FaultResult(
            "page",
            f"{TABS} tabs connecting at once, then half closing and half cut off",
            repeats,
            crowd_outcome,
            crowd_ok,
        ),
        _operator_stall(repeats),
    ]


def _camera_message() -> dict:
    from viser import _messages

    return _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(1.6, 1.1, 1.35),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.3, 0.0, 0.7),
        up_direction=(0.0, 0.0, 1.0),
    ).as_serializable_dict()


def _inputs_valid(inputs) -> list[str]:
    """The inputs showing a value that is no value for them: non-finite, out of range, not
    an option (their labels)."""
    bad = []
    for h in inputs:
        v, label = h.value, getattr(h, "label", "?")
        options = getattr(h, "options", None)
        if options is not None:
            if v not in tuple(options):
                bad.append(label)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            lo, hi = getattr(h, "min", None), getattr(h, "max", None)
            if not np.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
                bad.append(label)
    return bad


async def _drain(ws) -> None:
    """Read and drop what the server sends (a client that does not read stalls it)."""
    with contextlib.suppress(Exception):
        while True:
            await ws.recv()


def _operator_stall(repeats: int) -> FaultResult:
    """The page's operator thread stalls: its IK solve blocks for `STALL` seconds while the
    page drives (no tab needed: ``drive_without_client``) and the operator drags a hand
    target 10 cm. The watchdog must damp the arms 0.5 s after the last command, the
    simulation must run on through it (no wall-clock gap between ticks near the stall's
    length, and the rate through it at least 90 % of real time or of the rate the same
    machine ran just before it: a loaded machine's own pace is not the stall's doing), and
    the first command after the stall must ask for where the palms are (not lunge to
    targets the robot was not following)."""

    app, watch, ticks, log = _watched_app(drive_without_client=True)
    e = app.engine
    solve = e.ik.solve
    stall = threading.Event()

    def stalled(*args, **kwargs):
        if stall.is_set():
            stall.clear()
            time.sleep(STALL)
        return solve(*args, **kwargs)

    e.ik.solve = stalled
    timeout = e.session.controller.config.watchdog_timeout
    dt = e.sim.control_dt
    delays, rates, paces, holes, gaps = [], [], [], [], []
    app.start()
    e.session.listeners.append(log)
    try:
        time.sleep(1.0)
        for _ in range(repeats):
            n0 = len(ticks)
            before_stall = [t for t in ticks[:n0] if t[1] >= ticks[n0 - 1][1] - 0.8]
            paces.append((before_stall[-1][0] - before_stall[0][0]) / (before_stall[-1][1] - before_stall[0][1]))
            stall.set()
            time.sleep(0.2)
            start = e.operator.hand_targets()[0][0].copy()
            for k in range(1, 11):  # the operator drags a gizmo 10 cm meanwhile
                e.set_hand_target(0, start + np.array([0.01 * k, 0.0, 0.0]))
                time.sleep(0.05)
            time.sleep(STALL + 0.5)
            window = ticks[n0:]
            damp = next((k for k, t in enumerate(window) if t[2] == "damping: watchdog"), None)
            if damp is None:
                delays.append(float("inf"))
                continue
            before = window[:damp]
            last_cmd = max((k for k in range(1, len(before)) if before[k][3] is not before[k - 1][3]), default=0)
            delays.append(window[damp][0] - before[last_cmd][0] if before else float("inf"))
            rates.append((window[-1][0] - window[0][0]) / (window[-1][1] - window[0][1]))
            holes.append(max(b[1] - a[1] for a, b in zip(window, window[1:])))
            resumed = next((k for k in range(damp, len(window)) if window[k][2] == "active"), None)
            if resumed is None:
                gaps.append(float("inf"))
                continue
            gaps.append(_command_gaps(window, resumed))  # the commands of the first 0.3 s after resuming
    finally:
        e.session.listeners.remove(log)
        app.stop()
    ok = (
        len(gaps) == repeats
        and all(d <= timeout + 2 * dt for d in delays)
        and all(r >= 0.9 * min(1.0, p) for r, p in zip(rates, paces))
        and all(h < STALL / 3 for h in holes)
        and all(g <= 0.02 for g in gaps)
        and not watch.violations
    )
    outcome = (
        f"damping {max(delays):.3f} s after the last command; simulation at {min(rates, default=0):.2f}x real time "
        f"or more through the stall ({min(paces, default=0):.2f}x just before it; longest pause between ticks "
        f"{1000 * max(holes, default=float('inf')):.0f} ms); the commands of the 0.3 s after it {100 * max(gaps, default=float('inf')):.1f} cm "
        "from the palms at most; motor commands within limits and rate"
    )
    if watch.violations:
        outcome += f"; {watch.violations[0]}"
    return FaultResult(
        "page",
        f"the operator thread stalls {STALL:.1f} s (its IK solve blocks) while the page drives",
        repeats,
        outcome,
        ok,
    )


def _watched_app(**options):
    """A bottle-scene `TeleopApp` (not started) on a free port, its `MotorWatch`, and the
    tick log list with the listener that fills it (`_tick_log`; add it once started)."""
    from hmc_app.teleop.app import TeleopApp

    app = TeleopApp("lift_bottle", port=free_port(), **options)
    watch = MotorWatch(app.engine.session)
    ticks: list[tuple] = []
    return app, watch, ticks, _tick_log(app.engine, watch, ticks)


def _tick_log(engine, watch: MotorWatch, ticks: list[tuple]):
    """A session listener: the torque promise checked, and per tick (robot time, wall time,
    mode, command, palm_pos, pelvis_pos, pelvis_rot) appended to `ticks`."""

    def log(rec) -> None:
        watch.check(rec)
        snap = engine.runner.snapshot()
        ticks.append(
            (
                rec.state.time,
                time.perf_counter(),
                rec.mode,
                rec.command,
                snap.palm_pos,
                snap.pelvis_pos,
                snap.pelvis_rot,
            )
        )

    return log


def _command_gaps(window: list[tuple], start: int, seconds: float = 0.3) -> float:
    """Largest distance [m] from the palms of the hand targets of the commands in `seconds`
    after `window[start]` (rows: robot time, wall time, mode, command, palm_pos,
    pelvis_pos, pelvis_rot)."""
    gap = 0.0
    for t in window[start:]:
        if t[0] > window[start][0] + seconds:
            break
        if t[3] is not None:
            target_w = t[5] + np.asarray(t[3].targets.palm_position).reshape(2, 3) @ t[6].T
            gap = max(gap, float(np.linalg.norm(target_w - t[4], axis=1).max()))
    return gap


#: The heartbeat's stall threshold [s] for the Chromium tabs of the browser faults: a
#: software-rendered page on a loaded machine answers only at its next frame (see the
#: browser tests); the page's 1 s default is tested headless.
BROWSER_STALE_AFTER = 3.0


def _kill_renderers(browser) -> list[int]:
    """SIGKILL every renderer process of `browser` (its one tab's, and a spare's if any),
    found through the DevTools protocol's process list: a tab killed as the OS kills one."""
    import os
    import signal

    cdp = browser.new_browser_cdp_session()
    try:
        info = cdp.send("SystemInfo.getProcessInfo")
    finally:
        cdp.detach()
    pids = [int(p["id"]) for p in info.get("processInfo", []) if p.get("type") == "renderer"]
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return pids


def browser_faults(repeats: int) -> list[FaultResult]:
    """A Chromium tab is killed in the middle of a gizmo drag (its renderer process gets
    SIGKILL, the mouse button still down): the server must drop the tab, the
    arms go to damping 0.5 s after the commands stop, the simulation run on; a new tab then
    drives from where the palms are and its own drag moves the palm. Needs Chromium and
    Playwright (`pip install -e '.[test]'`)."""
    from hmc_app.bench.page_driver import TAB_VIEWPORT, drag_hand_arrow, open_tab, sync_playwright_for, wait_for
    from hmc_app.headless import CHROMIUM, CHROMIUM_ARGS

    sync_playwright = sync_playwright_for("the browser faults")
    app, watch, ticks, log = _watched_app(stale_after=BROWSER_STALE_AFTER)
    e = app.engine

    gone, damped, gaps, followed, problems, palm_moves = [], [], [], [], [], []
    app.start()
    e.session.listeners.append(log)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))

            def new_tab():
                known = set(app.server.get_clients())
                page = browser.new_page(viewport={"width": TAB_VIEWPORT[0], "height": TAB_VIEWPORT[1]})
                return page, open_tab(app, page, known)

            home = e.operator.hand_targets()  # the hands' targets at the start (world frame)
            for _ in range(repeats):
                page, client = new_tab()
                if not wait_for(lambda: app.link.driving() and e.session.controller.status.mode == "active", 60):
                    problems.append("the tab never drove the robot")
                    break
                drag_hand_arrow(app, page, client=client, release=False)  # the button stays down
                n0, t_kill = len(ticks), time.perf_counter()
                killed = _kill_renderers(browser)  # the tab's renderer process dies mid-drag
                if not killed:
                    problems.append("no renderer process to kill")
                    break
                if not wait_for(lambda: len(app.server.get_clients()) == 0, 15):
                    problems.append("the killed tab stayed connected")
                    break
                gone.append(time.perf_counter() - t_kill)
                if not wait_for(lambda: e.session.controller.status.mode == "damping: watchdog", 5):
                    problems.append("no damping after the tab was killed")
                    break
                window = ticks[n0:]
                damp = next(k for k, t in enumerate(window) if t[2] == "damping: watchdog")
                damped.append(window[damp][1] - t_kill)
                with contextlib.suppress(Exception):
                    page.close()
                page, client = new_tab()  # the operator opens the page again
                n1 = len(ticks)
                if not wait_for(lambda: e.session.controller.status.mode == "active", 60):
                    problems.append("a new tab did not drive again")
                    break
                time.sleep(0.5)
                window = ticks[n1:]
                resumed = next((k for k, t in enumerate(window) if t[2] == "active"), None)
                gaps.append(float("inf") if resumed is None else _command_gaps(window, resumed))
                palm0 = e.snapshot().palm_pos[1].copy()
                axis, shift = drag_hand_arrow(app, page, client=client, hand=1)
                # the palm follows as far as the arm reaches: 2 cm, or half the gizmo's move if less
                need = min(0.5 * shift, 0.02)
                moved = lambda p0=palm0, a=axis, d=need: (e.snapshot().palm_pos[1] - p0) @ a > d  # noqa: E731
                followed.append(wait_for(moved, 15))
                time.sleep(1.0)
                palm_moves.append(float((e.snapshot().palm_pos[1] - palm0) @ axis))
                if not followed[-1]:
                    problems.append(
                        f"the palm moved {palm_moves[-1] * 100:.1f} cm of the gizmo's {shift * 100:.1f} cm "
                        f"(mode {e.session.controller.status.mode}, driving {app.link.driving()})"
                    )
                for h in range(2):  # the operator brings the hands back before the next repeat
                    e.set_hand_target(h, home[0][h], home[1][h])
                time.sleep(2.0)
                page.close()
                wait_for(lambda: len(app.server.get_clients()) == 0, 15)
            browser.close()
    finally:
        e.session.listeners.remove(log)
        running = e.runner.running and e.runner.error is None
        app.stop()
    ok = (
        not problems
        and running
        and len(followed) == repeats
        and all(followed)
        and all(g <= 0.02 for g in gaps)
        and not watch.violations
    )
    if ok:
        outcome = (
            f"the tab left the server {max(gone):.1f} s after the kill, damping {max(damped):.1f} s after the kill; "
            f"simulation running; a new tab drove again from where the palms were ({100 * max(gaps):.1f} cm) and "
            f"its drag moved the palm {100 * min(palm_moves):.1f} cm; motor commands within limits and rate"
        )
    else:
        outcome = "; ".join(problems + watch.violations[:2]) or f"running={running} gaps={gaps} followed={followed}"
    return [FaultResult("browser", "a Chromium tab killed in the middle of a gizmo drag", repeats, outcome, ok)]
