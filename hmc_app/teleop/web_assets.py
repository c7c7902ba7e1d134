"""The page's own front-end assets: theme, logo, favicon and page scripts (`web_assets/`).

Where the folder is found (`web_assets_dir`): `web_assets/` beside the `hmc_app` package in
a source checkout, which is also what an editable install (`pip install -e .`) reads; a
plain `pip install .` installs the folder as data files, `<prefix>/share/hmc_app/web_assets`,
found through the installed distribution's file list.

What viser (1.1.1) lets a page change, and how each asset reaches the page:

* `theme.json`: title, panel label, brand colour, dark mode, panel width, share button,
  through `GuiApi.configure_theme` and `GuiApi.set_panel_label`.
* the logo (theme "logo"): the titlebar image (`viser.theme.TitlebarImage`), sent inline as
  a `data:` URL. viser's HTTP server serves its own client build and nothing else (its root
  folder is fixed, with no route for an application's files), so no asset has a URL of its
  own on the page's server.
* the favicon (theme "favicon") and the document title: viser's client page hard-codes its
  `<title>` and icon and has no setting for them; `page.js` sets both in the tab.
* `page.js` and `heartbeat.js` run in the page through viser's `RunJavascriptMessage`, which
  its client evaluates with `new Function` (viser sends plotly.js that way). viser has no
  public call that sends one, so `run_page_script` queues it on the server's or a tab's
  message stream: the one private hook used here. Where a viser lacks it, the page keeps
  viser's title and icon and the heartbeat gets no page report (`run_page_script` returns
  False); control is unaffected.
"""

from __future__ import annotations

import base64
import importlib.metadata
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import viser
from viser.theme import TitlebarConfig, TitlebarImage

from hmc_app.errors import WebAssetError

__all__ = [
    "WebAssetError",
    "Theme",
    "WebAssets",
    "web_assets_dir",
    "load_theme",
    "load_web_assets",
    "script_call",
    "run_page_script",
    "apply_web_assets",
    "THEME_FILE",
    "PAGE_SCRIPT",
    "HEARTBEAT_SCRIPT",
]

#: The theme file, in the assets folder.
THEME_FILE = "theme.json"
#: The script that sets the page's title and icon (see the module docstring).
PAGE_SCRIPT = "page.js"
#: The page's side of the heartbeat (`hmc_app.teleop.heartbeat`).
HEARTBEAT_SCRIPT = "heartbeat.js"

_INSTALLED_FOLDER = ("share", "hmc_app", "web_assets")
_CONTROL_WIDTHS = ("small", "medium", "large")
_MIME_TYPES = {".svg": "image/svg+xml", ".png": "image/png"}
_HEX_COLOR = re.compile(r"#[0-9a-fA-F]{6}")


@dataclass(frozen=True)
class Theme:
    """The page's look, as `theme.json` states it.

    title: the browser tab's title; panel_label: the label atop the control panel;
    logo, favicon: image file names in the assets folder (.svg or .png); logo_alt: the
    logo's alternative text; brand_color: (r, g, b), 0-255 each (viser derives its
    ten-shade palette from it); dark_mode: viser's dark colour scheme; control_width:
    the control panel's width ("small", "medium", "large"); show_share_button: viser's
    button that opens a public share link (a link that lets anyone drive the robot)."""

    title: str
    panel_label: str
    logo: str
    logo_alt: str
    favicon: str
    brand_color: tuple[int, int, int]
    dark_mode: bool
    control_width: Literal["small", "medium", "large"]
    show_share_button: bool

    def __post_init__(self) -> None:
        for name in ("title", "panel_label", "logo", "logo_alt", "favicon"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise WebAssetError(f"theme {name!r} must be a non-empty string, got {value!r}")
        for name in ("logo", "favicon"):
            value = getattr(self, name)
            if Path(value).name != value or Path(value).suffix.lower() not in _MIME_TYPES:
                raise WebAssetError(
                    f"theme {name!r} must name an .svg or .png file in the assets folder, got {value!r}"
                )
        color = self.brand_color
        if (
            not isinstance(color, tuple)
            or len(color) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in color)
        ):
            raise WebAssetError(f"theme 'brand_color' must be three integers 0-255, got {color!r}")
        for name in ("dark_mode", "show_share_button"):
            if not isinstance(getattr(self, name), bool):
                raise WebAssetError(f"theme {name!r} must be true or false, got {getattr(self, name)!r}")
        if self.control_width not in _CONTROL_WIDTHS:
            raise WebAssetError(
                f"theme 'control_width' must be one of {', '.join(_CONTROL_WIDTHS)}, got {self.control_width!r}"
            )

    @property
    def brand_hex(self) -> str:
        """The brand colour as `#rrggbb`."""
        return "#{:02x}{:02x}{:02x}".format(*self.brand_color)


@dataclass(frozen=True)
class WebAssets:
    """The assets the app sends to the page, read and checked once.

    root: the folder they came from; theme: `theme.json`; logo_url, favicon_url: the
    theme's logo and favicon as `data:` URLs; page_js, heartbeat_js: the page scripts'
    sources (each a function of one config object, see `script_call`)."""

    root: Path
    theme: Theme
    logo_url: str
    favicon_url: str
    page_js: str
    heartbeat_js: str

    def page_script(self) -> str:
        """`page.js` called with the theme's title, favicon and colour."""
        return script_call(
            self.page_js,
            {"title": self.theme.title, "faviconUrl": self.favicon_url, "themeColor": self.theme.brand_hex},
        )


def _installed_dir() -> Path | None:
    """The folder a non-editable install put the assets in, if any."""
    try:
        files = importlib.metadata.distribution("hmc_app").files or []
    except importlib.metadata.PackageNotFoundError:
        return None
    for f in files:
        parts = Path(str(f)).parts
        if parts[-1] == THEME_FILE and tuple(parts[-4:-1]) == _INSTALLED_FOLDER:
            return Path(str(f.locate())).resolve().parent
    return None


def web_assets_dir() -> Path:
    """The assets folder: the source checkout's `web_assets/` (beside `hmc_app/`), else the
    installed copy. Raises `WebAssetError` naming both places when neither has a theme."""
    checkout = Path(__file__).resolve().parents[2] / "web_assets"
    if (checkout / THEME_FILE).is_file():
        return checkout
    installed = _installed_dir()
    if installed is not None and (installed / THEME_FILE).is_file():
        return installed
    raise WebAssetError(
        f"no web assets folder: neither {checkout} nor an installed "
        f"{'/'.join(_INSTALLED_FOLDER)} holds {THEME_FILE} (reinstall hmc_app)"
    )


def _parse_color(value: Any) -> tuple[int, int, int]:
    if isinstance(value, str) and _HEX_COLOR.fullmatch(value):
        return int(value[1:3], 16), int(value[3:5], 16), int(value[5:7], 16)
    if isinstance(value, list):
        return cast(tuple[int, int, int], tuple(value))  # Theme checks length and range
    raise WebAssetError(f"theme 'brand_color' must be '#rrggbb' or [r, g, b], got {value!r}")


def load_theme(path: str | Path) -> Theme:
    """Read and check a theme file (JSON object with exactly `Theme`'s fields;
    `brand_color` as `"#rrggbb"` or `[r, g, b]`). Raises `WebAssetError`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise WebAssetError(f"theme file {path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WebAssetError(f"theme file {path} cannot be read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise WebAssetError(f"theme file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise WebAssetError(f"theme file {path} must hold a JSON object, got {type(data).__name__}")
    fields = list(Theme.__dataclass_fields__)
    missing = [f for f in fields if f not in data]
    unknown = sorted(set(data) - set(fields))
    if missing or unknown:
        raise WebAssetError(
            f"theme file {path}: "
            + "; ".join(
                ([f"missing {', '.join(missing)}"] if missing else [])
                + ([f"unknown {', '.join(unknown)}"] if unknown else [])
            )
            + f" (fields: {', '.join(fields)})"
        )
    try:
        return Theme(**{**data, "brand_color": _parse_color(data["brand_color"])})
    except WebAssetError as exc:
        raise WebAssetError(f"theme file {path}: {exc}") from None


def _read_text(root: Path, name: str) -> str:
    try:
        text = (root / name).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise WebAssetError(f"web asset {root / name} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WebAssetError(f"web asset {root / name} cannot be read: {exc}") from None
    if not text.strip():
        raise WebAssetError(f"web asset {root / name} is empty")
    return text


def _data_url(root: Path, name: str) -> str:
    path = root / name
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise WebAssetError(f"web asset {path} not found") from None
    except OSError as exc:
        raise WebAssetError(f"web asset {path} cannot be read: {exc}") from None
    kind = _MIME_TYPES[path.suffix.lower()]
    if kind == "image/png" and not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise WebAssetError(f"web asset {path} is not a PNG image")
    if kind == "image/svg+xml" and b"<svg" not in data:
        raise WebAssetError(f"web asset {path} is not an SVG image")
    return f"data:{kind};base64,{base64.b64encode(data).decode('ascii')}"


def load_web_assets(root: str | Path | None = None) -> WebAssets:
    """Read the assets in `root` (default: `web_assets_dir()`): the theme, the images it
    names and the page scripts. Raises `WebAssetError` for anything missing or malformed."""
    root = web_assets_dir() if root is None else Path(root)
    if not root.is_dir():
        raise WebAssetError(f"web assets folder {root} not found")
    theme = load_theme(root / THEME_FILE)
    return WebAssets(
        root=root,
        theme=theme,
        logo_url=_data_url(root, theme.logo),
        favicon_url=_data_url(root, theme.favicon),
        page_js=_read_text(root, PAGE_SCRIPT),
        heartbeat_js=_read_text(root, HEARTBEAT_SCRIPT),
    )


def script_call(source: str, config: dict[str, Any]) -> str:
    """A script that calls `source`, a JavaScript function expression `(config) => {...}`
    (the form of the assets' scripts; a final `;` is allowed), with `config` as JSON."""
    expression = source.strip().removesuffix(";")
    return f"({expression}\n)({json.dumps(config)});"


def run_page_script(target: viser.ViserServer | viser.ClientHandle, source: str) -> bool:
    """Run the JavaScript `source` in the page: in every tab, present and future, for a
    server (the message stays in viser's replay, so each new tab runs it on connecting),
    in one tab for a client. False where this viser has no way to send it (nothing sent)."""
    from viser import _messages

    message = getattr(_messages, "RunJavascriptMessage", None)
    attr = "_websock_server" if isinstance(target, viser.ViserServer) else "_websock_connection"
    stream = getattr(target, attr, None)
    if message is None or stream is None or not hasattr(stream, "queue_message"):
        return False
    stream.queue_message(message(source=source))
    return True


def apply_web_assets(server: viser.ViserServer, assets: WebAssets) -> bool:
    """Give `server`'s page the assets' look: panel label, theme and titlebar logo through
    viser's theme API, then the title and favicon through `page.js` (every tab). Returns
    whether the page script could be sent (see `run_page_script`)."""
    theme = assets.theme
    server.gui.set_panel_label(theme.panel_label)
    logo = TitlebarImage(image_url_light=assets.logo_url, image_url_dark=None, image_alt=theme.logo_alt, href=None)
    server.gui.configure_theme(
        titlebar_content=TitlebarConfig(buttons=None, image=logo),
        control_width=theme.control_width,
        dark_mode=theme.dark_mode,
        show_share_button=theme.show_share_button,
        brand_color=theme.brand_color,
    )
    return run_page_script(server, assets.page_script())
