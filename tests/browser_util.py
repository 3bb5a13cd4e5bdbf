"""Headless Chromium helpers for deftransfer's pages: launch, open, screenshot, decode PNG.

Playwright drives the system Chromium (no ``playwright install``: no downloads);
WebGL renders through SwiftShader there. The PNG decoder uses only zlib and
numpy, so the browser tests need no imaging library.

``screenshot(html_path, png_path)`` is the one-call entry point for scripts, e.g.
for the README pictures::

    from tests.browser_util import screenshot
    screenshot("out/correspondence.html", "docs/correspondence.png")
"""

from __future__ import annotations

import base64
import os
import shutil
import struct
import weakref
import zlib
from pathlib import Path

import numpy as np

from deftransfer.web import DIV_ID as PLOT_ID

#: Where a page draws its meshes, from each scene's camera, and what plotly hovers
#: (window.probe): see :func:`add_probe`.
PROBE = Path(__file__).resolve().parent / "browser" / "probe.js"

#: Chromium flags that work headless in a container without a GPU. WebGL falls
#: back to SwiftShader (software) with these; no extra GL flag is needed.
LAUNCH_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    # Chromium deprecates the silent software-WebGL fallback; opting in keeps
    # WebGL available (and the console free of the deprecation notice).
    "--enable-unsafe-swiftshader",
]


def chromium_path() -> str | None:
    """The Chromium binary to drive, or None when there is none."""
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


def missing_reason() -> str | None:
    """Why the browser tests cannot run here, or None when they can."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install playwright)"
    if chromium_path() is None:
        return "no Chromium binary (/usr/bin/chromium or chromium on PATH)"
    return None


def launch(playwright):
    """Launch headless Chromium with :data:`LAUNCH_ARGS`."""
    return playwright.chromium.launch(executable_path=chromium_path(), args=LAUNCH_ARGS)


#: Tabs that OpenedPage.close gave back, per browser, for the next OpenedPage: a tab that
#: has run plotly.min.js once compiles it again from V8's cache of its renderer in 0.2 s
#: instead of 1.3 s (a new tab is a new context, a new renderer and no cache), so a plot
#: page opens in about 1.5 s instead of 3 s here.
_FREE_TABS: dict[int, list] = {}


class OpenedPage:
    """A page opened from a file, with the console errors and page errors it raised.

    The tab is a fresh one or one another OpenedPage closed (navigated to about:blank,
    its listeners gone, resized): nothing of the earlier page is left but the compiled
    scripts."""

    def __init__(self, browser, html_path: str | os.PathLike, *, width: int = 1000,
                 height: int = 600, timeout_ms: float = 15000) -> None:
        self.errors: list[str] = []
        self._free = _FREE_TABS.setdefault(id(browser), [])
        self.page = None
        while self._free and self.page is None:
            tab = self._free.pop()
            self.page = None if tab.is_closed() else tab
        if self.page is None:
            self.page = browser.new_page(viewport={"width": width, "height": height})
        else:
            self.page.set_viewport_size({"width": width, "height": height})
        self.page.on("console", self._console)
        self.page.on("pageerror", self._page_error)
        # (``timeout_ms`` above playwright's 30 s also waits that long for the load: a
        # machine shared by many jobs can take longer to parse plotly.js)
        self.page.goto(Path(html_path).resolve().as_uri(), timeout=max(30_000, timeout_ms))
        # A plot page (with plotly.js loaded) draws asynchronously: wait for it.
        if self.page.evaluate("id => !!(window.Plotly && document.getElementById(id))", PLOT_ID):
            wait_for_plot(self.page, timeout_ms=timeout_ms)

    def _console(self, msg) -> None:
        if msg.type == "error":
            self.errors.append(f"console.error: {msg.text}")

    def _page_error(self, err) -> None:
        self.errors.append(f"pageerror: {err}")

    def close(self) -> None:
        """Give the tab back for the next page (its document unloaded)."""
        page, self.page = self.page, None
        if page is None or page.is_closed():
            return
        page.remove_listener("console", self._console)
        page.remove_listener("pageerror", self._page_error)
        try:
            page.goto("about:blank")
        except Exception:  # a tab that cannot navigate any more is not reused
            page.close()
            return
        self._free.append(page)


def wait_for_plot(page, *, timeout_ms: float = 15000) -> None:
    """Wait until plotly has drawn the plot (and its WebGL scenes) in ``page``."""
    page.wait_for_function(
        """id => {
            const gd = document.getElementById(id);
            return gd && gd._fullLayout && gd._fullLayout._size
                && (!gd._fullLayout._has('gl3d') || gd.querySelector('canvas'));
        }""",
        arg=PLOT_ID,
        timeout=timeout_ms,
    )
    wait_frames(page)


def wait_frames(page, n: int = 3) -> None:
    """Let the browser draw ``n`` animation frames (WebGL draws on requestAnimationFrame)."""
    page.evaluate(
        """n => new Promise(done => {
            const step = k => k ? requestAnimationFrame(() => step(k - 1)) : done();
            step(n);
        })""",
        n,
    )


def add_probe(page) -> None:
    """Load tests/browser/probe.js into a page that has drawn (for :func:`hovered` and
    :func:`clear_points`)."""
    page.add_script_tag(path=PROBE)


#: Where hovered() left the mouse on each page.
_MOUSE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def hovered(page, x: float, y: float) -> dict | None:
    """Move the mouse to (x, y) and return what plotly reports hovering there,
    ``{"curve": trace, "point": index}``, or None (needs :func:`add_probe`). A move onto
    where the mouse already is starts 3 px away, so that plotly sees a move."""
    if _MOUSE.get(page) == (x, y):
        page.mouse.move(x - 3, y - 3)
        wait_frames(page, 2)
    page.evaluate("() => { probe.hovered = undefined; }")
    page.mouse.move(x, y)
    _MOUSE[page] = (x, y)
    for _ in range(40):
        wait_frames(page, 1)
        h = page.evaluate("() => probe.hovered")
        if h is not None:
            return h
    return None


def hover_text(page) -> str:
    """The text of plotly's hover labels on the page."""
    return page.evaluate("() => Array.from(document.querySelectorAll('.hovertext'))"
                         ".map(e => e.textContent).join(' ')")


def clear_points(page, scene: str, trace: int, count: int, seed: int,
                 **options) -> list[tuple[float, float, dict]]:
    """``count`` cursor positions on trace ``trace`` drawn in ``scene`` whose front-most
    triangle and nearest corner are unambiguous, each at a different vertex: ``(x, y,
    frontCorner)`` (probe.js; ``options`` go to probe.samples). Needs :func:`add_probe`."""
    points: list[tuple[float, float, dict]] = []
    # (every sample's front corner in one call, from one projection of the mesh: a call
    # and a projection per sample took 1.4 s for 40 points)
    found = page.evaluate("""([scene, trace, count, seed, options]) => {
        const drawn = probe.screen(scene, trace);
        return probe.samples(scene, trace, count, seed, options).map(
            ([x, y]) => [x, y, probe.frontCorner(scene, trace, x, y, drawn)]);
    }""", [scene, trace, 10 * count, seed, options])
    for x, y, best in found:
        if (best and best["margin"] > 2 and best["cornerGap"] > 2 and best["depthGap"] > 1e-4
                and all(p[2]["vertex"] != best["vertex"] for p in points)):
            points.append((x, y, best))
        if len(points) == count:
            break
    assert len(points) == count, "too few clear points to aim at"
    return points


def screenshot(html_path: str | os.PathLike, png_path: str | os.PathLike, width: int = 1000,
               height: int = 600) -> Path:
    """Open a page in headless Chromium and save a PNG of its viewport.

    Raises
    ------
    RuntimeError
        If Playwright or Chromium is missing, or the page raised errors.
    """
    from playwright.sync_api import sync_playwright

    from deftransfer.output import write_bytes_atomic

    reason = missing_reason()
    if reason:
        raise RuntimeError(f"cannot take screenshots: {reason}")
    with sync_playwright() as p:
        browser = launch(p)
        try:
            opened = OpenedPage(browser, html_path, width=width, height=height)
            data = opened.page.screenshot(type="png")
            if opened.errors:
                raise RuntimeError(f"{html_path}: " + "; ".join(opened.errors))
        finally:
            browser.close()
    write_bytes_atomic(png_path, data)
    return Path(png_path)


def pixels(page) -> np.ndarray:
    """The page's viewport as drawn, an (h, w, 3) int array of RGB.

    Asked of Chromium's DevTools with ``optimizeForSpeed``: the same pixels as
    ``page.screenshot``, but a PNG whose rows all use the "up" filter, which
    :func:`png_pixels` undoes with numpy (a default screenshot's Paeth rows are undone
    byte by byte in Python: 0.3 s for 900 x 560 pixels, against 7 ms)."""
    session = page.context.new_cdp_session(page)
    try:
        shot = session.send("Page.captureScreenshot", {"format": "png", "optimizeForSpeed": True})
    finally:
        session.detach()
    return png_pixels(base64.b64decode(shot["data"]))[..., :3].astype(int)


def png_pixels(data: bytes) -> np.ndarray:
    """Decode an 8-bit RGB or RGBA, non-interlaced PNG into an (h, w, 3 or 4) uint8 array.

    Enough for browser screenshots; raises ValueError on anything else.
    """
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG file")
    pos, idat = 8, []
    width = height = channels = 0
    while pos < len(data):
        (length,), kind = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            width, height, depth, color, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if depth != 8 or color not in (2, 6) or interlace:
                raise ValueError(f"unsupported PNG (depth {depth}, colour type {color})")
            channels = 3 if color == 2 else 4
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
    stride = width * channels
    rows = raw.reshape(height, stride + 1)
    out = np.zeros((height, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    for y in range(height):
        kind, line = rows[y, 0], rows[y, 1:].astype(np.int32)
        if kind == 0:
            cur = line
        elif kind == 2:  # up
            cur = (line + prev) & 0xFF
        elif kind == 1:  # sub: a running sum per channel
            cur = np.cumsum(line.reshape(width, channels), axis=0).reshape(-1) & 0xFF
        else:
            cur = _unfilter_sequential(kind, line, prev, channels)
        out[y] = cur
        prev = cur.astype(np.int32)
    return out.reshape(height, width, channels)


def _unfilter_sequential(kind: int, line: np.ndarray, prev: np.ndarray, bpp: int) -> np.ndarray:
    """Undo the average (3) or Paeth (4) filter of one row (each byte needs its left neighbour)."""
    x = line.tolist()
    b = prev.tolist()
    n = len(x)
    if kind == 3:
        for i in range(n):
            a = x[i - bpp] if i >= bpp else 0
            x[i] = (x[i] + ((a + b[i]) >> 1)) & 0xFF
    elif kind == 4:
        for i in range(n):
            if i >= bpp:
                a, c = x[i - bpp], b[i - bpp]
            else:
                a = c = 0
            p = a + b[i] - c
            pa, pb, pc = abs(p - a), abs(p - b[i]), abs(p - c)
            pred = a if (pa <= pb and pa <= pc) else (b[i] if pb <= pc else c)
            x[i] = (x[i] + pred) & 0xFF
    else:
        raise ValueError(f"bad PNG filter type {kind}")
    return np.array(x, np.int32)
