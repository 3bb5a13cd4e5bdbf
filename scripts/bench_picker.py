"""Time the marker picker in headless Chromium: hover-to-paint and click-to-paint.

    python scripts/bench_picker.py [--data ../shared/data] [--clicks 20] [--hovers 20]
                                   [--root DIR] [--size 1280x800]

For each pair (horse -> camel with its 124 markers, low-poly cat -> dog with its 41),
``deftransfer markers`` writes the page (with the code in ``--root``, this checkout by
default: point it at a copy of an older commit to compare), Chromium opens it, and the
mouse is moved onto front-facing vertices of both meshes:

- *hover*: from the ``mousemove`` event to the paint after plotly reports the vertex
  (``plotly_hover``), over ``--hovers`` moves;
- *click*: from the ``pointerup`` event to the paint after the page has handled it,
  over ``--clicks`` clicks (a source vertex, then a target vertex: each click redraws the
  markers, the second adds a pair).

"The paint" is the first ``requestAnimationFrame`` after the update, then a task after
it (so the frame's WebGL work has been issued). Medians and maxima are printed in a
Markdown table. The machine's load moves these numbers: run it when it is quiet, and
compare runs made together.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from browser_util import PROBE, launch, missing_reason, wait_frames  # noqa: E402

PLOT = "document.getElementById('deftransfer-plot')"

# Timestamps: the last mousemove / pointerup, and the paint after plotly's hover / after
# the page has handled the click (window's bubbling listener runs after the page's own).
LISTEN = f"""() => {{
    const gd = {PLOT};
    const after = done => requestAnimationFrame(() => setTimeout(
        () => done(performance.now()), 0));
    window.__bench = {{move: 0, hover: null, up: 0, painted: null}};
    window.addEventListener('mousemove', e => {{ window.__bench.move = e.timeStamp; }}, true);
    gd.on('plotly_hover', e => {{
        const p = e.points[0], b = window.__bench;
        after(t => {{ b.hover = {{curve: p.curveNumber, point: p.pointNumber, t}}; }});
    }});
    window.addEventListener('pointerup', e => {{
        const b = window.__bench;
        b.up = e.timeStamp;
        b.painted = null;
        after(t => {{ b.painted = t; }});
    }});
}}"""


def write_page(code_root: Path, s: Path, t: Path, m: Path, out: Path) -> Path:
    env = dict(os.environ, PYTHONPATH=str(code_root))
    subprocess.run([sys.executable, "-m", "deftransfer", "markers", str(s), str(t),
                    "--markers", str(m), "--out", str(out), "-q"], check=True, env=env,
                   cwd=code_root, stdout=subprocess.DEVNULL)
    return out / "markers.html"


def hover(page, x: float, y: float) -> tuple[dict | None, float]:
    """Move onto (x, y) in one step from where the mouse is (another vertex); what plotly
    hovers there and the move-to-paint time in ms (None if it reports nothing new)."""
    page.evaluate("() => { window.__bench.hover = null; }")
    page.mouse.move(x, y)
    h = None
    for _ in range(60):
        h = page.evaluate("() => window.__bench.hover")
        if h is not None:
            break
        wait_frames(page, 1)
    if h is None:
        return None, float("nan")
    return h, h["t"] - page.evaluate("() => window.__bench.move")


def click(page) -> float:
    """Click where the mouse is; the pointerup-to-paint time in ms."""
    page.mouse.down()
    page.mouse.up()
    page.wait_for_function("() => window.__bench.painted !== null", timeout=30_000)
    return page.evaluate("() => window.__bench.painted - window.__bench.up")


def bench(browser, html: Path, clicks: int, hovers: int, size: tuple[int, int]) -> dict:
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    page.goto(html.resolve().as_uri())
    page.wait_for_function(f"() => {PLOT} && {PLOT}.dataset.ready === '1'", timeout=120_000)
    wait_frames(page, 5)
    page.evaluate(LISTEN)
    page.add_script_tag(path=PROBE)
    # Front-facing triangles' interiors, not under another element, one per triangle.
    options = {"minArea": 20, "frontFacing": True, "margin": 10, "onTop": True, "tries": 200}
    points = {side: page.evaluate("a => probe.samples(...a)",
                                  [scene, trace, 4 * max(clicks, hovers), 11 + trace, options])
              for side, scene, trace in (("source", "scene", 0), ("target", "scene2", 1))}
    hover_ms: list[float] = []
    for k in range(hovers):
        side = ("source", "target")[k % 2]
        h, ms = hover(page, *points[side][k // 2])
        if h is not None:
            hover_ms.append(ms)
    click_ms: list[float] = []
    used: set[int] = set(v for v, _ in page.evaluate(
        "() => Array.from(document.querySelectorAll('#pairs li .pair'))"
        ".map(e => e.textContent.split(' → ').map(Number))"))
    rows0 = page.locator("#pairs li").count()
    order = {"source": iter(points["source"][hovers:]), "target": iter(points["target"][hovers:])}
    side = "source"
    while len(click_ms) < clicks:
        try:
            x, y = next(order[side])
        except StopIteration:
            break
        # Arrive from another vertex of the same mesh, as a hand does (a move from the
        # other mesh can end in that mesh's late unhover).
        hover(page, *next(order[side], (x + 6, y + 6)))
        wait_frames(page, 3)
        h, _ = hover(page, x, y)
        # only mesh vertices (not a marker label), and a source vertex in no pair yet
        if h is None or h["curve"] != (0 if side == "source" else 1) or (
                side == "source" and h["point"] in used):
            continue
        click_ms.append(click(page))
        if side == "source":
            used.add(h["point"])
        side = "target" if side == "source" else "source"
    added = page.locator("#pairs li").count() - rows0
    page.close()
    if errors:
        raise RuntimeError(f"{html}: page errors: {errors}")
    return {"hover": hover_ms, "click": click_ms, "added": added}


def pairs(data: Path) -> dict[str, tuple[Path, Path, Path]]:
    su, low = data / "sumner", data / "lowpoly"
    found = {
        "horse → camel": (su / "horse-poses/horse-reference.obj",
                          su / "camel-poses/camel-reference.obj", su / "markers-horse-camel.yml"),
        "cat → dog (low-poly)": (low / "cat/cat_reference.obj", low / "dog/dog_reference.obj",
                                 low / "markers-cat-dog.yml"),
    }
    return {k: v for k, v in found.items() if all(p.is_file() for p in v)}


def summary(ms: list[float]) -> str:
    if not ms:
        return "n/a"
    return f"{statistics.median(ms):.0f} / {max(ms):.0f} ms"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--root", default=str(ROOT), help="the deftransfer checkout to run")
    parser.add_argument("--clicks", type=int, default=20)
    parser.add_argument("--hovers", type=int, default=20)
    parser.add_argument("--size", default="1280x800", help="the window, WIDTHxHEIGHT")
    args = parser.parse_args()
    reason = missing_reason()
    if reason:
        print(f"bench_picker: {reason}", file=sys.stderr)
        return 1
    found = pairs(Path(args.data).resolve())
    if not found:
        print(f"bench_picker: no reference meshes in {args.data}", file=sys.stderr)
        return 1
    size = tuple(int(n) for n in args.size.lower().split("x"))
    from playwright.sync_api import sync_playwright

    print(f"| pair | hover (median / max of {args.hovers}) | "
          f"click to paint (median / max of {args.clicks}) | pairs added |")
    print("|---|---|---|---|")
    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        browser = launch(p)
        try:
            for k, (name, (s, t, m)) in enumerate(found.items()):
                html = write_page(Path(args.root), s, t, m, Path(tmp) / str(k))
                r = bench(browser, html, args.clicks, args.hovers, size)
                print(f"| {name} | {summary(r['hover'])} | {summary(r['click'])} | "
                      f"{r['added']} |", flush=True)
        finally:
            browser.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
