"""Screenshot of the running teleoperation page, for the README (web_assets/screenshot.png).

Starts the teleop app (`TeleopApp`) on a free local port, opens its page in Debian's headless
Chromium (/usr/bin/chromium, driven by Playwright, software WebGL), waits until the page has
drawn the 3-D scene, starts the simulation and lets it run a few seconds, and writes a PNG
of the whole page. The PNG is
optimised and, when it is still over `--max-kb`, reduced to a 256-colour palette.

    .venv/bin/python tools/screenshot.py                      # web_assets/screenshot.png
    .venv/bin/python tools/screenshot.py --out /tmp/page.png --width 1600 --height 900

Software rendering on two cores draws about one frame a second: the waits are generous.
"""

from __future__ import annotations

import argparse
import io
import os
import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from PIL import Image

from hmc_app.headless import CHROMIUM, CHROMIUM_ARGS

ROOT = Path(__file__).resolve().parent.parent
#: Seconds without a heartbeat answer before the page counts as stalled: the page answers
#: once per drawn frame, about one a second here (see tests/test_teleop_browser.py).
STALE_AFTER = 3.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.1)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def _say(t0: float, what: str) -> None:
    print(f"[{time.monotonic() - t0:5.1f} s] {what}", file=sys.stderr, flush=True)


def _png(image: Image.Image, max_bytes: int) -> bytes:
    """`image` as an optimised PNG; a 256-colour palette version when that is over `max_bytes`."""
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    if out.tell() <= max_bytes:
        return out.getvalue()
    out = io.BytesIO()
    image.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        out, format="PNG", optimize=True
    )
    return out.getvalue()


def take(
    out: Path,
    *,
    task: str = "wipe_table",
    width: int = 1280,
    height: int = 800,
    settle: float = 8.0,
    max_bytes: int = 300_000,
    timeout: float = 240.0,
) -> int:
    """Write the page's screenshot to `out`; returns its size [bytes]. `settle`: seconds to let
    the page draw once it shows the scene; `timeout`: the most seconds any one wait may take."""
    from playwright.sync_api import sync_playwright

    from hmc_app.teleop.app import TeleopApp

    t0 = time.monotonic()
    app = TeleopApp(task, port=_free_port(), stale_after=STALE_AFTER)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
            try:
                page = browser.new_page(viewport={"width": width, "height": height})
                page.goto(app.url, wait_until="domcontentloaded", timeout=1e3 * timeout)
                page.wait_for_selector("canvas", timeout=1e3 * timeout)
                page.get_by_role("button", name="Cartesian impedance").wait_for(timeout=1e3 * timeout)
                page.wait_for_function("(t) => document.title === t", arg=app.assets.theme.title, timeout=1e3 * timeout)
                _wait_for(lambda: app.link.status().page_fps is not None, timeout, "the page's frame rate")
                _say(t0, f"page up at {app.url} ({app.link.status().text()})")
                # The simulation starts once the page is up, so the picture shows the episode's
                # first seconds rather than however long the page took to load.
                app.start()
                _wait_for(lambda: app.engine.sim.time > 2.0, timeout, "the simulation to run")
                _say(t0, "simulation running")
                # The headless browser renders in software and viser says so in a notification:
                # a fact of this browser, not of the page.
                page.evaluate("""() => {
                    for (const n of document.querySelectorAll('.mantine-Notification-root')) {
                        if (n.textContent.includes('Software WebGL')) n.remove();
                    }
                }""")
                time.sleep(settle)

                box = page.locator("canvas").first.bounding_box(timeout=1e3 * timeout)
                assert box is not None, "the 3-D canvas is not displayed"
                crop = (int(box["x"]), int(box["y"]), int(box["x"] + box["width"]), int(box["y"] + box["height"]))
                shots: list[Image.Image] = []

                def scene_drawn() -> bool:
                    # One screenshot of the whole page, judged by its canvas: each one takes
                    # the page some seconds here.
                    shot = Image.open(io.BytesIO(page.screenshot(timeout=1e3 * timeout))).convert("RGB")
                    pixels = np.asarray(shot.crop(crop), dtype=float)
                    shots.append(shot)
                    return pixels.std() > 10.0 and len(np.unique(pixels.reshape(-1, 3) // 16, axis=0)) > 20

                _wait_for(scene_drawn, timeout, "the 3-D canvas to show the scene")
                image = shots[-1]
                _say(t0, f"screenshot taken (t = {app.engine.sim.time:.1f} s simulated)")
            finally:
                browser.close()
    finally:
        app.stop()
    data = _png(image, max_bytes)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(data)
    return len(data)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Screenshot of the running teleoperation page (web_assets/screenshot.png)."
    )
    parser.add_argument("--out", type=Path, default=ROOT / "web_assets" / "screenshot.png", help="PNG to write")
    parser.add_argument("--task", default="wipe_table", help="scene to show")
    parser.add_argument("--width", type=int, default=1280, help="viewport width [px]")
    parser.add_argument("--height", type=int, default=800, help="viewport height [px]")
    parser.add_argument(
        "--settle", type=float, default=8.0, help="seconds to let the page draw once the scene is up [s]"
    )
    parser.add_argument("--max-kb", type=int, default=300, help="size above which the PNG gets a palette [kB]")
    args = parser.parse_args(argv)
    if not os.path.exists(CHROMIUM):
        print(f"{CHROMIUM} not found: install Debian's chromium package", file=sys.stderr)
        return 1
    size = take(
        args.out, task=args.task, width=args.width, height=args.height, settle=args.settle, max_bytes=1000 * args.max_kb
    )
    print(f"{args.out}: {size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
