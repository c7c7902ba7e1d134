"""The teleop page in a real headless Chromium (Debian's `chromium`), driven by Playwright.

Skips, saying why, when /usr/bin/chromium or the playwright package is missing (install:
`apt-get install chromium` and `pip install playwright`; no browser download is needed).
The screenshot lands in test-artifacts/teleop_page.png.

The heartbeat's stall threshold is 3 s here rather than the page's 1 s: this software-
rendered (SwiftShader) headless page draws one or two frames a second on a loaded 2-core
machine, and the page answers a heartbeat only at its next frame (round trips of 0.1-2 s
measured), so 1 s would count the healthy page as stalled now and then. The 1 s default
is tested headless (tests/test_teleop.py).
"""

from __future__ import annotations

import contextlib
import io
import os
import time
from pathlib import Path

import numpy as np
import pytest

from hmc_app.bench.page_driver import TAB_VIEWPORT, drag_hand_arrow, wait_for
from hmc_app.headless import CHROMIUM, CHROMIUM_ARGS
from hmc_app.teleop.address import free_port

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
STALE_AFTER = 3.0  # [s] see the module docstring
RATE_LIMIT_PER_TICK = 2.0  # [N m] per 2 ms tick (the controller's 1000 N m/s)

if not os.path.exists(CHROMIUM):
    pytest.skip(
        f"{CHROMIUM} not found: install Debian's chromium package to run the browser test", allow_module_level=True
    )
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")


@pytest.fixture(scope="module")
def app():
    from hmc_app.teleop.app import TeleopApp

    app = TeleopApp("wipe_table", port=free_port(), stale_after=STALE_AFTER)
    app.start()
    yield app
    app.stop()


@pytest.fixture(scope="module")
def page(app):
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        page = browser.new_page(viewport={"width": TAB_VIEWPORT[0], "height": TAB_VIEWPORT[1]})
        page.goto(app.url, wait_until="domcontentloaded", timeout=60_000)
        page.wait_for_selector("canvas", timeout=60_000)
        yield page
        browser.close()


def _open_tab(page, name: str) -> None:
    """Opens the panel tab `name` from the keyboard (focus, Enter), as the tab strip's
    keyboard pattern allows. A pointer click is hit-tested first, and on a loaded machine a
    panel still laying itself out may sit over the strip for longer than Playwright waits."""
    page.get_by_role("tab", name=name, exact=True).press("Enter", timeout=30_000)


def test_page_renders_the_robot_in_the_3d_canvas(app, page):
    from PIL import Image

    assert wait_for(lambda: app.client_count >= 1, 30), "the page never connected"
    page.get_by_role("button", name="Cartesian impedance").wait_for(timeout=30_000)
    time.sleep(2.0)  # let the scene stream in and the renderer draw a few frames
    # A clip of a page screenshot rather than the element's own screenshot: the latter waits
    # for the constantly redrawn canvas to be "stable", which a busy machine may not grant.
    box = page.locator("canvas").first.bounding_box(timeout=60_000)
    png = page.screenshot(clip=box, timeout=60_000)
    shot = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    assert shot.std() > 10.0, "the 3D canvas is blank"
    assert len(np.unique(shot.reshape(-1, 3) // 16, axis=0)) > 20, "the 3D canvas shows too few colours"
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "teleop_page.png"), timeout=60_000)


def test_connected_page_drives_the_robot(app, page):
    assert wait_for(lambda: app.engine.session.controller.status.mode == "active", 10)
    assert wait_for(lambda: app.engine.command_rate.rate > 20, 10)


def test_mode_button_changes_the_blend_weights(app, page):
    before = app.engine.operator.weights.copy()
    assert before[2] < 0.5
    page.get_by_role("button", name="Cartesian impedance").dispatch_event("click")  # see the next test
    assert wait_for(lambda: app.engine.operator.mode == "cartesian_impedance")
    assert wait_for(lambda: app.engine.session.controller.weights[2] > 0.9), app.engine.session.controller.weights


def _slider_value(page, label: str) -> float | None:
    """The value the page shows on the slider labelled `label` (its thumb's aria-valuenow)."""
    return page.evaluate(
        """(label) => {
        const l = [...document.querySelectorAll('label')].find(e => e.textContent.trim() === label);
        const root = l && document.getElementById(l.htmlFor);
        const thumb = root && root.querySelector('[role=slider]');
        return thumb ? Number(thumb.getAttribute('aria-valuenow')) : null;
    }""",
        label,
    )


def test_weight_sliders_follow_the_mode_buttons_without_becoming_input(app, page):
    """The mode button moves the blend weights; the page's per-expert weight sliders show
    them (the Mode tab is still the open one). The click is dispatched as a DOM event: a
    pointer click waits on the page's input pipeline, which a software-rendered page on a
    loaded machine may not serve within Playwright's 30 s."""
    page.get_by_role("button", name="Position", exact=True).dispatch_event("click")
    assert wait_for(lambda: app.engine.operator.mode == "position")
    assert wait_for(lambda: _slider_value(page, "g Position") == 1.0, 20), _slider_value(page, "g Position")
    assert wait_for(lambda: _slider_value(page, "g Cartesian impedance") == 0.0, 5)
    assert not app.engine.operator.direct  # following the blend did not turn into direct weights
    np.testing.assert_allclose(app.engine.operator.weights, [1, 0, 0, 0])


def test_stiffness_slider_changes_the_controller_stiffness(app, page):
    def stiffness() -> float:
        rec = app.engine.session.last
        return float(rec.command.profiles.cartesian_impedance.stiffness[0, 0])

    assert wait_for(lambda: app.engine.session.last.command is not None)
    before = stiffness()
    _open_tab(page, "Gains")
    thumb = page.get_by_role("slider").first
    thumb.wait_for(timeout=10_000)
    thumb.focus()
    for _ in range(10):
        page.keyboard.press("ArrowRight")
    assert wait_for(lambda: stiffness() > before + 50.0), (before, stiffness())
    assert app.engine.operator.cartesian_stiffness[0] > before
    page.screenshot(path=str(ARTIFACTS / "teleop_gains.png"), timeout=60_000)


def test_a_frozen_page_takes_the_robot_to_damping_and_resumes_without_a_jump(app, page):
    """The page's JavaScript is frozen (CDP Debugger.pause; its connection stays open):
    the heartbeat goes unanswered, commands stop, the watchdog damps the arms; unfrozen,
    the page answers and the robot is driven again from where it is."""
    e = app.engine
    assert wait_for(lambda: app.link.driving() and e.session.controller.status.mode == "active", 30)
    log = []  # (mode, tau_ff) every control tick, from the simulation thread
    listener = lambda rec: log.append((rec.mode, rec.motor.tau_ff.copy()))  # noqa: E731
    e.session.listeners.append(listener)
    cdp = page.context.new_cdp_session(page)
    paused = []
    cdp.on("Debugger.paused", lambda event: paused.append(time.monotonic()))
    cdp.on("Debugger.resumed", lambda event: paused.clear())
    cdp.send("Debugger.enable")
    try:
        t0 = time.monotonic()
        cdp.send("Debugger.pause")
        end = t0 + 30
        while not paused and time.monotonic() < end:
            page.wait_for_timeout(50)  # lets Playwright deliver the CDP events
        assert paused, "the page's JavaScript did not pause within 30 s"
        paused_at = paused[0]
        assert wait_for(lambda: not app.link.driving(), STALE_AFTER + 3.0), app.link.status()
        t_stop = time.monotonic() - t0
        assert wait_for(lambda: e.session.controller.status.mode == "damping: watchdog", 3.0)
        t_damped = time.monotonic() - t0
        assert len(app.server.get_clients()) == 1  # still connected: only the heartbeat could tell
        assert "has not answered" in app.status_text(e.session.last)[1]
    finally:
        if paused:
            cdp.send("Debugger.resume")
    # The unfrozen page first works through the scene updates queued while it was frozen;
    # on a loaded machine that takes a while.
    assert wait_for(lambda: app.link.driving(), 60), app.link.status()
    assert wait_for(lambda: e.session.controller.status.mode == "active", 5)
    palm = e.snapshot().palm_pos.copy()
    time.sleep(1.0)
    e.session.listeners.remove(listener)
    cdp.detach()
    modes = [m for m, _ in log]
    taus = np.array([tau for _, tau in log])
    assert "damping: watchdog" in modes and modes[-1] == "active"
    assert np.abs(np.diff(taus, axis=0)).max() <= RATE_LIMIT_PER_TICK + 1e-9  # no torque jump
    assert np.linalg.norm(e.snapshot().palm_pos - palm, axis=1).max() < 0.03  # no jump to an old target
    # (a page already busy when asked to pause freezes only at its next script statement)
    print(
        f"frozen page: commands stopped {t_stop:.1f} s after the pause request, damping after {t_damped:.1f} s "
        f"(paused {paused_at - t0:.1f} s after the request)"
    )


def test_policy_tab_runs_a_shipped_policy_with_ensembling_and_hands_back(app, page):
    """The Policy tab: the ensembling checkbox and "Run policy" start a checkpoint from
    models/ driving the robot from its own head-camera frames; "Stop policy" hands back to
    the gizmos. Clicks are DOM events (see the weight-slider test)."""
    e = app.engine
    _open_tab(page, "Policy")
    box = page.get_by_label("Temporal ensembling (ACT, m = 0.01)")
    box.wait_for(timeout=30_000)
    box.dispatch_event("click")
    assert wait_for(lambda: box.is_checked(), 10)
    page.get_by_role("button", name="Run policy").dispatch_event("click")
    assert wait_for(lambda: e.policy is not None, 60), "the policy did not start"
    op = e.policy
    assert op.ensemble == 0.01
    assert wait_for(lambda: op.actions >= 25, 60), op.actions  # about a second of policy actions
    with e._policy_lock:  # the simulation thread acts under it
        assert len(op.image_ages) == op.actions  # a prediction at every action ...
        assert set(op.image_ages) == {0}  # ... from a frame of its own tick
    # the policy's command is the one in force (the simulation applies it at its next tick)
    assert wait_for(lambda: e.session.last.command is e.last_command, 10)
    assert wait_for(lambda: "Policy running" in page.content() and "ensembling" in page.content(), 30)
    page.get_by_role("button", name="Stop policy (back to the gizmos)").dispatch_event("click")
    assert wait_for(lambda: e.policy is None, 30)
    assert wait_for(
        lambda: (
            e.last_command is not None
            and e.last_command is not op
            and e.session.last.command.modality == e.operator.modality
        ),
        10,
    )


def test_script_tab_runs_the_scripted_expert_and_the_status_names_its_phase(app, page):
    """The Script tab: "Run scripted expert" resets the scene and lets the task's
    multi-expert script drive; the page's status line names the running phase and its
    expert; "Stop script" hands back to the gizmos."""
    e = app.engine
    _open_tab(page, "Script")
    page.get_by_role("button", name="Run scripted expert").dispatch_event("click", timeout=30_000)
    assert wait_for(lambda: e.script is not None and e.phase is not None, 60), "the script did not start"
    text = lambda: page.locator("body").inner_text(timeout=30_000)  # noqa: E731 - the rendered text
    assert wait_for(lambda: "script phase: approach (position" in text(), 60)
    # The page runs in real time: the wipe's approach (crouch, then over the first line)
    # takes about 2.5 simulated seconds; the press that follows may last only half a second,
    # so the page is asked for any later phase, by the name the script gives it.
    later = ("press (hybrid", "wipe (hybrid", "lift (position")
    assert wait_for(lambda: any(f"script phase: {p}" in text() for p in later), 120), e.phase
    page.get_by_role("button", name="Stop script (back to the gizmos)").dispatch_event("click")
    assert wait_for(lambda: e.script is None, 30)
    assert wait_for(lambda: "script phase" not in text(), 30)


def test_record_tab_collects_numbered_episodes_with_save_and_next(app, page, tmp_path):
    """The Record tab's dataset collection, as an operator uses it: type the dataset's
    name once, "Record episode", then "Save and next" saves each episode as the next
    number, moves the scene to the next seed and records again; "Discard and reset" drops
    the episode in progress."""
    app.recording.folder = tmp_path.resolve()  # not the repository's recordings/
    e = app.engine
    seed0 = e.seed
    _open_tab(page, "Record")
    # viser's text input is not tied to its label: the first input after the label's text
    name = page.locator(
        "xpath=//label[normalize-space()='Dataset name']/following::*[self::input or self::textarea][1]"
    )
    name.wait_for(timeout=30_000)
    name.fill("browser demos")
    name.press("Enter")
    assert wait_for(lambda: app.dashboard.col_name.value == "browser demos", 15)
    page.get_by_role("button", name="Record episode").dispatch_event("click")
    assert wait_for(lambda: app.collection.recording_episode, 30), "no episode started"
    folder = tmp_path / "browser_demos"
    for n in (1, 2):
        time.sleep(0.5)
        page.get_by_role("button", name="Save and next").dispatch_event("click")
        # saved (its index line written: a recording's file is there from its start) and the next one running
        assert wait_for(lambda n=n: len(app.collection.rows()) == n and app.collection.recording_episode, 60)
    assert e.seed == seed0 + 2
    text = lambda: page.locator("body").inner_text(timeout=30_000)  # noqa: E731 - the rendered text
    assert wait_for(lambda: "browser_demos: 2 episodes" in text(), 30), text()
    page.get_by_role("button", name="Discard and reset").dispatch_event("click")
    assert wait_for(lambda: not app.recording.recording, 30)
    saved = ["episode_000001.mcap", "episode_000002.mcap"]
    # the discarded episode's file goes once its writer has stopped
    assert wait_for(lambda: sorted(p.name for p in folder.glob("*.mcap")) == saved, 30), list(folder.iterdir())
    assert len((folder / "collection.jsonl").read_text().splitlines()) == 2


def test_head_camera_panel_shows_live_frames_on_the_page(app, page):
    """ "Show head camera" starts the panel's own renderer; the page's image changes with the
    frames it is sent, and hiding the panel stops the renderer (also when a check fails, so
    the renderer does not load the tests after it)."""
    box = page.get_by_label("Show head camera")
    box.wait_for(timeout=30_000)
    box.dispatch_event("click")
    try:
        assert wait_for(lambda: app.camera.frames >= 3, 60), app.camera.error

        def source() -> str:  # the src of the first image after the panel's label, '' while there is none
            return page.evaluate(
                """() => {
                const label = [...document.querySelectorAll('*')].find(
                    e => e.childElementCount === 0 && e.textContent.trim() === 'head camera');
                if (!label) return '';
                const it = document.evaluate('following::img[1]', label, null, XPathResult.FIRST_ORDERED_NODE_TYPE, null);
                return (it.singleNodeValue && it.singleNodeValue.getAttribute('src')) || '';
            }"""
            )

        # a software-rendered page on a loaded machine lays a newly shown panel out late
        assert wait_for(lambda: source().startswith(("blob:", "data:")), 90), "the page shows no camera image"
        first = source()
        assert wait_for(lambda: source() != first, 60), "the page's image did not change"
    finally:
        if app.camera.shown:
            box.dispatch_event("click")
    assert wait_for(lambda: app.camera._thread is None, 30)


#: A larger tab [px] for a drag onto a moving gizmo.
LARGE_VIEWPORT = (1400, 900)


@contextlib.contextmanager
def _viewport(page, size: tuple[int, int]):
    """The tab resized to `size` for the block (the page's camera follows the new canvas),
    then back to `TAB_VIEWPORT`."""
    page.set_viewport_size({"width": size[0], "height": size[1]})
    time.sleep(1.0)  # the canvas and the client's camera take the new size
    try:
        yield
    finally:
        page.set_viewport_size({"width": TAB_VIEWPORT[0], "height": TAB_VIEWPORT[1]})


def _drag_right_hand_arrow(app, page) -> tuple[np.ndarray, float]:
    """The mouse drags the right hand gizmo's arrow, found on screen through the tab's own
    camera (`hmc_app.bench.page_driver`), and lets go. In the larger tab: at `TAB_VIEWPORT`
    the arrow can be about 30 px long on screen, a target the press missed now and then."""
    with _viewport(page, LARGE_VIEWPORT):
        return drag_hand_arrow(app, page, hand=1)


def test_dragging_a_hand_gizmos_arrow_with_the_mouse_moves_the_palm(app, page):
    """As a person does it: the right hand gizmo's arrow is found on screen by projecting it
    through the tab's own camera (no fixed pixels), the mouse presses on it, drags along it
    and lets go; the gizmo, the hand target and then the simulated palm move that way."""
    palm0 = app.engine.snapshot().palm_pos[1].copy()
    target0 = app.engine.operator.hand_targets()[0][1].copy()
    axis, shift = _drag_right_hand_arrow(app, page)
    in_pelvis = app.engine.snapshot().pelvis_rot.T @ axis  # the hand targets are in the pelvis frame
    assert wait_for(lambda: (app.engine.operator.hand_targets()[0][1] - target0) @ in_pelvis > 0.5 * shift, 10)
    assert wait_for(lambda: (app.engine.snapshot().palm_pos[1] - palm0) @ axis > 0.5 * shift, 15), (
        "the simulated palm did not follow the gizmo"
    )


def test_grabbing_a_gizmo_while_a_policy_drives_takes_over_and_hand_back_returns_it(app, page):
    """A policy drives; the operator drags a hand gizmo with the mouse: control passes to
    the operator (the policy held, not stopped) and the palm follows the gizmo; the Policy
    tab's "Hand back" gives the same policy the robot again."""
    e = app.engine
    _open_tab(page, "Policy")
    page.get_by_role("button", name="Run policy").dispatch_event("click")
    assert wait_for(lambda: e.policy is not None and e.control_owner == "policy", 60), "the policy did not start"
    op = e.policy
    assert wait_for(lambda: op.actions >= 5, 60)
    # a short drag (20 px, a few cm here), so the gizmo stays where the arm can reach; the arms
    # move under the policy, so the tab is made larger for it (its arrows longer on screen)
    with _viewport(page, LARGE_VIEWPORT):
        drag_hand_arrow(app, page, hand=1, pixels=20.0)
    assert wait_for(lambda: e.control_owner == "operator", 10), e.control_owner
    assert e.policy is None and e.held_policy is op
    gizmo = app.gizmos.hands[1]

    def gap() -> float:  # [m] from the simulated palm to where the operator's gizmo is
        return float(np.linalg.norm(e.snapshot().palm_pos[1] - np.array(gizmo.position)))

    assert wait_for(lambda: gap() < 0.03, 15), f"the palm stayed {gap():.3f} m from the gizmo"
    page.get_by_role("button", name="Hand back").dispatch_event("click")
    assert wait_for(lambda: e.policy is op and e.control_owner == "policy", 30)
    actions = op.actions
    assert wait_for(lambda: op.actions > actions, 30)  # acting again
    page.get_by_role("button", name="Stop policy (back to the gizmos)").dispatch_event("click")
    assert wait_for(lambda: e.policy is None, 30)


def test_a_page_in_a_child_process_answers_like_the_page_and_reports_its_errors(app, tmp_path):
    """`RemotePage`: the tab's Playwright client in its own process. Plain results come back
    as data, other objects as proxies usable in a chain; a failing call raises one line in
    the parent and the child goes on serving."""
    from hmc_app.bench.page_driver import tab_client
    from hmc_app.bench.remote_page import RemotePage, RemotePageError

    known = set(app.server.get_clients())
    with RemotePage(str(tmp_path), viewport=(800, 500), nice=0) as page:
        page.goto(app.url, wait_until="domcontentloaded", timeout=60_000)
        page.wait_for_selector("canvas", timeout=60_000)
        client = tab_client(app, known=known, timeout=60)  # the tab connected to this server
        box = page.locator("canvas").first.bounding_box(timeout=60_000)
        assert isinstance(box, dict) and box["width"] > 100 and box["height"] > 100
        with pytest.raises(RemotePageError) as err:
            page.get_by_role("button", name="no such button", exact=True).click(timeout=500)
        assert "\n" not in str(err.value) and "Timeout" in str(err.value)
        assert page.evaluate("1 + 2") == 3  # still serving
        assert client.client_id in app.server.get_clients()
    assert wait_for(lambda: client.client_id not in app.server.get_clients(), 30)  # closed with the context


def test_the_teleop_bench_times_the_loop_with_and_without_a_tab():
    from hmc_app.bench.teleop_bench import bench_teleop, format_teleop_bench

    r = bench_teleop(task="lift_bottle", ik_ticks=20, scene_seconds=1.5, steps=1, tab=True)
    assert set(r["loop"]) == {"no client", "no client, recording", "one Chromium tab"}
    for t in r["loop"].values():
        assert t["ticks"] > 300 and 0.0 < t["tick_p99_ms"] < 1e3 and 0 <= t["late"] <= t["ticks"]
    assert "one Chromium tab" in format_teleop_bench(r)
