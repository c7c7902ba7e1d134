"""The page's own assets (web_assets/): they load, they are checked, and the app really
sends them: the theme, logo and page scripts over viser's websocket (read here as a raw
client, the way the page reads them), the title, favicon and heartbeat report in a real
headless Chromium (skipped, saying why, without /usr/bin/chromium or playwright)."""

from __future__ import annotations

import base64
import glob
import json
import os
import socket
import time
import tomllib
from pathlib import Path

import pytest

from hmc_app.bench.page_driver import wait_for
from hmc_app.errors import HmcError
from hmc_app.headless import CHROMIUM, CHROMIUM_ARGS
from hmc_app.teleop.address import free_port
from hmc_app.teleop.heartbeat import FPS_WINDOW, ControlLink, PageReport, page_key, page_script_config
from hmc_app.teleop.web_assets import (
    HEARTBEAT_SCRIPT,
    PAGE_SCRIPT,
    THEME_FILE,
    WebAssetError,
    load_theme,
    load_web_assets,
    script_call,
    web_assets_dir,
)

ROOT = Path(__file__).resolve().parent.parent
ASSETS = ROOT / "web_assets"


def _theme_data() -> dict:
    return json.loads((ASSETS / THEME_FILE).read_text(encoding="utf-8"))


def _copy_assets(tmp_path: Path, **theme_changes) -> Path:
    """A copy of web_assets/ (without the screenshot) with `theme_changes` in its theme; a
    change to None drops that field."""
    folder = tmp_path / "assets"
    folder.mkdir(parents=True)
    for f in ASSETS.iterdir():
        if f.name != "screenshot.png":
            (folder / f.name).write_bytes(f.read_bytes())
    data = {**_theme_data(), **theme_changes}
    (folder / THEME_FILE).write_text(json.dumps({k: v for k, v in data.items() if v is not None}), encoding="utf-8")
    return folder


# -- the shipped files ------------------------------------------------------------------------
def test_the_checkout_folder_is_found_and_its_theme_loads_as_typed_values():
    assets = load_web_assets()
    assert web_assets_dir() == ASSETS and assets.root == ASSETS
    theme = assets.theme
    assert theme.title == "hmc_app — G1 teleoperation"
    assert theme.brand_color == (0x0E, 0x74, 0x90) and theme.brand_hex == "#0e7490"
    assert theme.control_width == "large" and theme.dark_mode is False and theme.show_share_button is False
    assert (
        assets.logo_url == "data:image/svg+xml;base64," + base64.b64encode((ASSETS / theme.logo).read_bytes()).decode()
    )
    assert base64.b64decode(assets.favicon_url.split(",", 1)[1]) == (ASSETS / theme.favicon).read_bytes()
    assert assets.page_js == (ASSETS / PAGE_SCRIPT).read_text(encoding="utf-8")
    assert assets.heartbeat_js == (ASSETS / HEARTBEAT_SCRIPT).read_text(encoding="utf-8")


def test_every_file_in_web_assets_is_used_and_listed_in_its_readme():
    theme = load_web_assets().theme
    loaded = {THEME_FILE, PAGE_SCRIPT, HEARTBEAT_SCRIPT, theme.logo, theme.favicon}
    used = loaded | {"screenshot.png", "README.md"}  # tools/screenshot.py writes; the README shows it
    present = {f.name for f in ASSETS.iterdir()}
    assert present == used, f"unused: {present - used}, missing: {used - present}"
    readme = (ASSETS / "README.md").read_text(encoding="utf-8")
    assert all(f"`{name}`" in readme for name in present), [n for n in present if f"`{n}`" not in readme]
    assert "](screenshot.png)" in readme
    assert '"web_assets" / "screenshot.png"' in (ROOT / "tools" / "screenshot.py").read_text(encoding="utf-8")


def test_a_plain_install_ships_every_file_the_loader_reads():
    """pyproject's data-files carry what `load_web_assets` reads to `share/hmc_app/web_assets`,
    the folder the loader looks in outside a checkout."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    patterns = config["tool"]["setuptools"]["data-files"]["share/hmc_app/web_assets"]
    shipped = {Path(f).name for p in patterns for f in glob.glob(str(ROOT / p))}
    theme = load_web_assets().theme
    assert {THEME_FILE, PAGE_SCRIPT, HEARTBEAT_SCRIPT, theme.logo, theme.favicon} <= shipped


def test_the_screenshot_shows_the_page_at_readme_size():
    from PIL import Image

    path = ASSETS / "screenshot.png"
    assert path.stat().st_size < 300_000
    with Image.open(path) as im:
        assert im.format == "PNG" and 1200 <= im.width <= 1400


# -- malformed assets -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "change, names",
    [
        ({"brand_color": "#0e749"}, "brand_color"),
        ({"brand_color": [300, 0, 0]}, "brand_color"),
        ({"brand_color": [14, 116]}, "brand_color"),
        ({"control_width": "huge"}, "control_width"),
        ({"dark_mode": "no"}, "dark_mode"),
        ({"title": ""}, "title"),
        ({"title": None}, "missing title"),
        ({"colour": "#ffffff"}, "unknown colour"),
        ({"logo": "../logo.svg"}, "logo"),
        ({"favicon": "favicon.ico"}, "favicon"),
    ],
)
def test_a_malformed_theme_raises_a_web_asset_error_naming_the_field(tmp_path, change, names):
    folder = _copy_assets(tmp_path, **change)
    with pytest.raises(WebAssetError, match=names) as info:
        load_web_assets(folder)
    assert isinstance(info.value, HmcError) and str(folder / THEME_FILE) in str(info.value)


@pytest.mark.parametrize(
    "text, says",
    [
        ("{ not json", "not valid JSON"),
        ("[1, 2]", "must hold a JSON object"),
    ],
)
def test_a_theme_file_that_is_not_a_json_object_raises_a_web_asset_error(tmp_path, text, says):
    path = tmp_path / THEME_FILE
    path.write_text(text, encoding="utf-8")
    with pytest.raises(WebAssetError, match=says):
        load_theme(path)


def test_missing_assets_raise_a_web_asset_error_naming_the_file(tmp_path):
    with pytest.raises(WebAssetError, match="not found"):
        load_theme(tmp_path / THEME_FILE)
    with pytest.raises(WebAssetError, match="folder .* not found"):
        load_web_assets(tmp_path / "nowhere")
    for name in ("logo.svg", "favicon.svg", PAGE_SCRIPT, HEARTBEAT_SCRIPT):
        folder = _copy_assets(tmp_path / name)
        (folder / name).unlink()
        with pytest.raises(WebAssetError, match=f"{name} not found"):
            load_web_assets(folder)


def test_an_image_that_is_not_what_its_name_says_raises_a_web_asset_error(tmp_path):
    folder = _copy_assets(tmp_path, logo="logo.png")
    (folder / "logo.png").write_bytes(b"GIF89a")
    with pytest.raises(WebAssetError, match="logo.png is not a PNG"):
        load_web_assets(folder)


def test_a_teleop_app_with_a_malformed_theme_fails_before_it_serves(tmp_path):
    from hmc_app.teleop.app import TeleopApp

    folder = _copy_assets(tmp_path, brand_color="teal")
    port = free_port()
    with pytest.raises(WebAssetError, match="brand_color"):
        TeleopApp("lift_bottle", port=port, web_assets=folder)
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # nothing was left listening


def test_a_script_call_runs_the_function_expression_with_its_json_config():
    call = script_call("(config) => {\n  x(config.a);\n};\n", {"a": "—"})
    assert call == '((config) => {\n  x(config.a);\n}\n)({"a": "\\u2014"});'


# -- the heartbeat's page report --------------------------------------------------------------
def test_a_page_report_is_parsed_from_the_heartbeat_value_and_junk_is_no_report():
    assert PageReport.parse('{"frames": 12, "visible": false}') == PageReport(12, False)
    for junk in (
        None,
        "",
        "null",
        "[1]",
        '{"frames": -1, "visible": true}',
        '{"frames": true, "visible": true}',
        '{"frames": 3}',
        '{"frames": 1.5, "visible": true}',
    ):
        assert PageReport.parse(junk) is None, junk


def test_the_link_turns_page_reports_into_a_frame_rate_and_shows_a_hidden_tab():
    link = ControlLink(clock=lambda: 0.0)
    link.connect(4, now=0.0)
    link.answered(4, rtt=0.01, now=0.2, page=PageReport(100, True))
    link.answered(4, rtt=0.01, now=0.2 + FPS_WINDOW / 2, page=PageReport(112, True))
    assert link.status(0.8).page_fps is None  # less than a window so far
    link.answered(4, rtt=0.01, now=0.2 + FPS_WINDOW, page=PageReport(130, True))
    st = link.status(1.3)
    assert st.page_fps == pytest.approx(30.0 / FPS_WINDOW) and st.page_visible is True
    assert st.text() == f"tab 4 in control (heartbeat 10 ms, page {30 / FPS_WINDOW:.0f} fps)"
    link.answered(4, rtt=0.01, now=1.4, page=PageReport(130, False))
    assert link.status(1.4).text().endswith(", tab hidden)")
    link.answered(4, rtt=0.01, now=1.6, page=PageReport(3, True))  # the page reloaded: a new window
    assert link.status(1.6).page_fps is None
    link.answered(4, rtt=0.01, now=1.8, page=None)  # no script: the answer counts, no report
    st = link.status(1.8)
    assert st.driving and st.page_fps is None and st.page_visible is None
    assert st.text() == "tab 4 in control (heartbeat 10 ms)"


def test_each_tab_gets_its_own_heartbeat_key_under_viser_storage_prefix():
    assert page_key(3) != page_key(4)
    assert page_script_config(3)["key"] == "viser-user:" + page_key(3)


# -- what the app sends -----------------------------------------------------------------------
#: What a page reports of its camera once it has drawn: viser counts a tab as connected
#: (and calls the app's connect callback) from that message on.
_CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [1.0, 1.0, 1.0],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 600,
    "image_width": 800,
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


def _receive_messages(url: str, wanted, timeout: float = 20.0) -> list[dict]:
    """The messages viser sends a client that connects to `url` as a page does (with its
    version's subprotocol, then its camera), decoded from viser's wire format (a 16-byte
    header, zstd-compressed msgpack), until `wanted(messages)` or `timeout`."""
    import msgspec
    import viser
    import zstandard
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    messages: list[dict] = []
    end = time.monotonic() + timeout
    with connect(
        url.replace("http", "ws"),
        subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
        max_size=None,
        open_timeout=timeout,
    ) as ws:
        ws.send(msgspec.msgpack.encode(_CAMERA))
        while time.monotonic() < end and not wanted(messages):
            try:
                frame = ws.recv(timeout=max(0.1, end - time.monotonic()))
            except TimeoutError:
                break
            assert isinstance(frame, bytes), "viser sends binary frames"
            size = int.from_bytes(frame[:8], "little")
            compressed = int.from_bytes(frame[8:16], "little")
            inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], max_output_size=size)
            messages.extend(msgspec.msgpack.decode(inner)["messages"])
    return messages


@pytest.fixture(scope="module")
def served_app():
    from hmc_app.teleop.app import TeleopApp

    app = TeleopApp("lift_bottle", port=free_port())  # serves once built; no simulation thread
    yield app
    app.stop()


def test_the_app_sends_the_theme_logo_and_page_scripts_over_viser_websocket(served_app):
    assets = served_app.assets
    theme = assets.theme

    def scripts(ms):
        return [m["source"] for m in ms if m["type"] == "RunJavascriptMessage"]

    def wanted(ms):
        return (
            len(scripts(ms)) >= 2
            and any(m["type"] == "ThemeConfigurationMessage" for m in ms)
            and any(m["type"] == "SetGuiPanelLabelMessage" for m in ms)
        )

    messages = _receive_messages(served_app.url, wanted)
    assert wanted(messages), sorted({m["type"] for m in messages})
    config = [m for m in messages if m["type"] == "ThemeConfigurationMessage"][-1]
    assert config["titlebar_content"]["image"]["image_url_light"] == assets.logo_url
    assert config["titlebar_content"]["image"]["image_alt"] == theme.logo_alt
    assert config["control_width"] == theme.control_width and config["dark_mode"] == theme.dark_mode
    assert config["show_share_button"] is theme.show_share_button
    primary = config["colors"][8]  # viser's shade for the colour it is given
    assert all(abs(int(primary[1 + 2 * i : 3 + 2 * i], 16) - c) <= 2 for i, c in enumerate(theme.brand_color)), primary
    assert [m["label"] for m in messages if m["type"] == "SetGuiPanelLabelMessage"][-1] == theme.panel_label
    sources = scripts(messages)
    assert assets.page_script() in sources
    heartbeat = [s for s in sources if s.startswith("(" + assets.heartbeat_js.strip().removesuffix(";"))]
    assert len(heartbeat) == 1
    keys = [json.loads(h[h.rindex(")(") + 2 : -2])["key"] for h in heartbeat]
    assert keys[0].startswith("viser-user:hmc-teleop-heartbeat/")


# -- in a real browser ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def browser_page(served_app):
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} not found: install Debian's chromium package to run the browser check")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")

    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(served_app.url, wait_until="domcontentloaded", timeout=60_000)
        yield page
        browser.close()


def test_the_page_shows_the_theme_title_favicon_and_titlebar_logo(served_app, browser_page):
    assets = served_app.assets
    browser_page.wait_for_function("(t) => document.title === t", arg=assets.theme.title, timeout=60_000)
    icons = browser_page.evaluate("[...document.querySelectorAll(\"link[rel~='icon']\")].map(l => l.href)")
    assert icons == [assets.favicon_url]
    assert (
        browser_page.evaluate("document.querySelector(\"meta[name='theme-color']\").content") == assets.theme.brand_hex
    )
    logo = browser_page.get_by_alt_text(assets.theme.logo_alt)
    logo.wait_for(timeout=60_000)
    assert logo.get_attribute("src") == assets.logo_url
    assert (
        browser_page.evaluate(
            "(s) => [...document.querySelectorAll('img')].find(i => i.src === s).naturalWidth", assets.logo_url
        )
        > 0
    )  # the browser decoded the image


def test_the_page_script_reports_its_frames_with_the_heartbeat(served_app, browser_page):
    assert wait_for(lambda: served_app.link.status().page_visible is True, 60), served_app.link.status()
    assert wait_for(lambda: served_app.link.status().page_fps is not None, 30), served_app.link.status()
    st = served_app.link.status()
    assert st.controller is not None and st.page_fps is not None
    assert st.page_fps > 0 and f"page {st.page_fps:.0f} fps" in st.text()
    stored = PageReport.parse(
        browser_page.evaluate("(k) => localStorage.getItem(k)", page_script_config(st.controller)["key"])
    )
    assert stored is not None and stored.frames > 0
