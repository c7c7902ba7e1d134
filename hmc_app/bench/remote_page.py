"""A Playwright page that lives in its own process, driven through a pipe.

Playwright's Python client receives every message its browser exchanges with the page,
websocket frames included (base64-decoded, JSON-parsed): a client in the app's process
spends the app's interpreter time on the page's whole scene stream, time the simulation
thread then waits for. An operator's browser runs on its own machine; to measure the app
as it runs for a user (`hmc bench soak`), the tab's client runs in a child process
(spawned: no threads or locks of the parent are inherited) and the parent calls it through
`RemotePage`, a proxy with the page's own API.

A call on the proxy, such as ``page.get_by_role("tab", name="Record").press("Enter")`` or
``page.locator("canvas").first.bounding_box()``, sends the chain of attribute names and the
call's arguments; the child walks the chain on the real objects and calls. A result that
pickles as plain data (None, numbers, text, lists and dicts of them) comes back as it is;
any other object (a Locator, the Mouse) stays in the child and comes back as a proxy of
its own. An exception in the child is raised in the parent as `RemotePageError` with the
child's one-line message.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from typing import Any

__all__ = ["RemotePage", "RemotePageError"]

_PLAIN = (type(None), bool, int, float, str, bytes)


class RemotePageError(RuntimeError):
    """A call on the remote page failed in the child (its message: the child's error)."""


def _plain(value: Any) -> bool:
    if isinstance(value, _PLAIN):
        return True
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


def _serve(conn, folder: str, viewport: tuple[int, int], nice: int) -> None:
    """The child: one Chromium page (`page_driver.launch_browser`), objects by id, calls
    answered until "close" or the pipe closes."""
    from hmc_app.bench.page_driver import launch_browser, sync_playwright_for

    try:
        os.nice(nice)
    except OSError:
        pass
    objects: dict[int, Any] = {}
    with sync_playwright_for("the remote page")() as pw:
        browser = launch_browser(pw, folder, nice=nice)
        objects[0] = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        conn.send(("value", None))  # ready
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                break
            if msg[0] == "close":
                break
            _, ref, chain, args, kwargs = msg
            try:
                obj = objects[ref]
                for name in chain:
                    obj = getattr(obj, name)
                result = obj(*args, **kwargs)
                if _plain(result):
                    conn.send(("value", result))
                else:
                    objects[len(objects)] = result
                    conn.send(("ref", len(objects) - 1))
            except Exception as exc:  # the parent raises it; this process goes on serving
                conn.send(("error", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"))
        browser.close()
    conn.close()


class _Proxy:
    """An object in the child (by id) and a chain of attribute names below it."""

    def __init__(self, owner: RemotePage, ref: int, chain: tuple[str, ...] = ()) -> None:
        self._owner, self._ref, self._chain = owner, ref, chain

    def __getattr__(self, name: str) -> _Proxy:
        if name.startswith("__"):
            raise AttributeError(name)
        return _Proxy(self._owner, self._ref, (*self._chain, name))

    def __call__(self, *args, **kwargs):
        return self._owner._call(self._ref, self._chain, args, kwargs)


class RemotePage(_Proxy):
    """Chromium with one page of `viewport` (width, height) [px], its Playwright client in
    a child process at niceness `nice`; `folder` holds the launch wrapper. Use as a context
    manager (the child's browser is closed on exit); attribute calls go to the page."""

    def __init__(self, folder: str, *, viewport: tuple[int, int], nice: int) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_serve, args=(child, folder, viewport, nice), daemon=True)
        self._process.start()
        child.close()
        super().__init__(self, 0)
        self._answer()  # the page is open

    def _answer(self):
        try:
            kind, value = self._conn.recv()
        except EOFError:
            raise RemotePageError("the browser process ended") from None
        if kind == "error":
            raise RemotePageError(value)
        return _Proxy(self, value) if kind == "ref" else value

    def _call(self, ref: int, chain: tuple[str, ...], args: tuple, kwargs: dict):
        self._conn.send(("call", ref, chain, args, kwargs))
        return self._answer()

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
            self._process.join(30)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(5)
        self._conn.close()

    def __enter__(self) -> RemotePage:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
