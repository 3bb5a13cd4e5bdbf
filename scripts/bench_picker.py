"""Time the marker picker in headless Chromium, and count what clicks on its labels pick.

    python scripts/bench_picker.py [--data ../shared/data] [--clicks 20] [--hovers 20]
                                   [--root DIR] [--size 1280x800] [--labels 40]
                                   [--label-sizes 1400x900,800x700] [--only NAME]

For each pair (horse -> camel with its 124 markers, low-poly cat -> dog with its 41, the
ICT whole head -> its identity008 with the model's 68 landmarks on both), ``deftransfer
markers`` writes the page (with the code in ``--root``, this checkout by default: point
it at a copy of an older commit to compare), Chromium opens it, and the mouse is moved
onto front-facing vertices of both meshes:

- *hover*: from the ``mousemove`` event to the paint after plotly reports the vertex
  (``plotly_hover``), over ``--hovers`` moves;
- *click*: from the ``pointerup`` event to the paint after the page has handled it,
  over ``--clicks`` clicks (a source vertex, then a target vertex: each click redraws the
  markers, the second adds a pair).

"The paint" is the first ``requestAnimationFrame`` after the update, then a task after
it (so the frame's WebGL work has been issued). Medians and maxima are printed in a
Markdown table. The machine's load moves these numbers: run it when it is quiet, and
compare runs made together.

Then, in each window of ``--label-sizes``, up to ``--labels`` cursor positions per mesh
where the pair labels are (10 px above each pair's point, where a label goes first) and
over the mesh: each is clicked (then Esc), and the table counts the clicks that picked
the front-most vertex under the cursor and those a label took (selected a pair). On the
whole head, it also counts clicks that landed on a vertex of a part the page starts
unpickable (eyes, teeth, lashes...), over random positions on the face.
"""

from __future__ import annotations

import argparse
import json
import os
import re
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


def open_page(browser, html: Path, size: tuple[int, int]):
    """The page, drawn, with the probe and the timestamps' listeners; page errors raise
    when it is closed (``page.errors``)."""
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    page.errors = []
    page.on("pageerror", lambda err: page.errors.append(str(err)))
    page.goto(html.resolve().as_uri(), wait_until="commit", timeout=120_000)
    page.wait_for_function(f"() => {PLOT} && {PLOT}.dataset.ready === '1'", timeout=120_000)
    wait_frames(page, 10)
    page.evaluate(LISTEN)
    page.add_script_tag(path=PROBE)
    return page


def bench(browser, html: Path, clicks: int, hovers: int, size: tuple[int, int]) -> dict:
    page = open_page(browser, html, size)
    errors = page.errors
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


def label_hits(page, count: int, seed: int, inner: dict[str, set[int]] | None = None
               ) -> dict[str, int]:
    """Click up to ``count`` positions per mesh where the labels are (10 px above each
    pair's point, over the mesh); the clicks that picked the front-most vertex, another
    vertex, a vertex of an unpickable part (``inner``), or that a label took."""
    out = {"positions": 0, "vertex": 0, "other vertex": 0, "label": 0, "nothing": 0,
           "inner": 0}
    ends = page.evaluate("() => Array.from(document.querySelectorAll('#pairs li .pair'))"
                         ".map(e => e.textContent.split(' → ').map(Number))")
    for c, (side, scene, trace) in enumerate((("source", "scene", 0), ("target", "scene2", 1))):
        spots = page.evaluate("""([scene, trace, vs, seed]) => {
            const {X, Y, rect: r} = probe.screen(scene, trace);
            let state = seed;
            const rand = () => (state = (state * 1103515245 + 12345) % 2147483648) / 2147483648;
            const out = vs.map(v => [X[v], Y[v] - 10]).filter(([x, y]) =>
                x > r.left + 2 && x < r.right - 2 && y > r.top + 2 && y < r.bottom - 2);
            for (let k = out.length - 1; k > 0; --k) {
                const j = Math.floor(rand() * (k + 1)); [out[k], out[j]] = [out[j], out[k]];
            }
            return out;
        }""", [scene, trace, sorted({e[c] for e in ends}), seed])
        taken = 0
        for x, y in spots:
            if taken >= count:
                break
            best = page.evaluate("a => probe.frontCorner(...a)", [scene, trace, x, y])
            if best is None or page.evaluate(
                    "([x, y]) => { const e = document.elementFromPoint(x, y);"
                    " return !!e && (e.tagName === 'rect' || e.tagName === 'CANVAS'); }",
                    [x, y]) is False:
                continue
            taken += 1
            out["positions"] += 1
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.up()
            wait_frames(page, 2)
            status = page.inner_text("#status")
            m = re.search(rf"\b{side} v (\d+)", status)
            if re.search(r"pair \d+ \(.*\) selected", status):
                out["label"] += 1
            elif m and int(m.group(1)) == best["vertex"]:
                out["vertex"] += 1
            elif m:
                out["other vertex"] += 1
            else:
                out["nothing"] += 1
            if m and inner and int(m.group(1)) in inner[side]:
                out["inner"] += 1
            page.keyboard.press("Escape")
    return out


def inner_clicks(page, count: int, seed: int, inner: dict[str, set[int]]) -> dict[str, int]:
    """Click ``count`` random front-facing positions per mesh (Esc after each): how many
    picked a vertex, and how many of those lie on a part the page starts unpickable."""
    out = {"positions": 0, "picked": 0, "inner": 0}
    for side, scene, trace in (("source", "scene", 0), ("target", "scene2", 1)):
        points = page.evaluate("a => probe.samples(...a)",
                               [scene, trace, count, seed + trace,
                                {"minArea": 2, "frontFacing": True, "margin": 10,
                                 "onTop": True, "tries": 200}])
        for x, y in points:
            out["positions"] += 1
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.up()
            wait_frames(page, 2)
            m = re.search(rf"\b{side} v (\d+)", page.inner_text("#status"))
            if m:
                out["picked"] += 1
                out["inner"] += int(m.group(1)) in inner[side]
            page.keyboard.press("Escape")
    return out


def pairs(data: Path, tmp: Path) -> dict[str, tuple[Path, Path, Path]]:
    su, low, ict = data / "sumner", data / "lowpoly", data / "ict-head"
    found = {
        "horse → camel": (su / "horse-poses/horse-reference.obj",
                          su / "camel-poses/camel-reference.obj", su / "markers-horse-camel.yml"),
        "cat → dog (low-poly)": (low / "cat/cat_reference.obj", low / "dog/dog_reference.obj",
                                 low / "markers-cat-dog.yml"),
    }
    if (ict / "vertex_indices.json").is_file():
        landmarks = json.loads((ict / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
        (tmp / "ict-landmarks.txt").write_text("".join(f"{v} {v}\n" for v in landmarks))
        found["ICT head → identity008"] = (ict / "generic_neutral_mesh.obj",
                                           ict / "identity008.obj", tmp / "ict-landmarks.txt")
    return {k: v for k, v in found.items() if all(p.is_file() for p in v)}


def inner_vertices(source: Path, target: Path) -> dict[str, set[int]]:
    """The vertices of the parts the picker starts unpickable (this checkout's rule)."""
    import numpy as np

    from deftransfer.io import read_mesh
    from deftransfer.web.picker import picker_parts

    out = {}
    for side, path in (("source", source), ("target", target)):
        mesh = read_mesh(path)
        parts = picker_parts(mesh.V, mesh.F, mesh.parts)
        inner = np.flatnonzero(parts.inner)
        out[side] = set(np.unique(mesh.F[np.isin(parts.of_triangle, inner)]).tolist())
    return out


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
    parser.add_argument("--labels", type=int, default=40,
                        help="cursor positions per mesh where the labels are (0: none)")
    parser.add_argument("--label-sizes", default="1400x900,800x700",
                        help="the windows the label clicks are made in")
    parser.add_argument("--only", default="", help="only the pairs whose name has this")
    args = parser.parse_args()
    reason = missing_reason()
    if reason:
        print(f"bench_picker: {reason}", file=sys.stderr)
        return 1
    size = tuple(int(n) for n in args.size.lower().split("x"))
    label_sizes = [tuple(int(n) for n in w.lower().split("x"))
                   for w in args.label_sizes.split(",") if w]
    from playwright.sync_api import sync_playwright

    rows = []
    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        found = {k: v for k, v in pairs(Path(args.data).resolve(), Path(tmp)).items()
                 if not args.only or args.only.lower() in k.lower()}
        if not found:
            print(f"bench_picker: no reference meshes in {args.data}", file=sys.stderr)
            return 1
        browser = launch(p)
        if args.clicks or args.hovers:
            print(f"| pair | hover (median / max of {args.hovers}) | "
                  f"click to paint (median / max of {args.clicks}) | pairs added |")
            print("|---|---|---|---|")
        try:
            for k, (name, (s, t, m)) in enumerate(found.items()):
                html = write_page(Path(args.root), s, t, m, Path(tmp) / str(k))
                if args.clicks or args.hovers:
                    r = bench(browser, html, args.clicks, args.hovers, size)
                    print(f"| {name} | {summary(r['hover'])} | {summary(r['click'])} | "
                          f"{r['added']} |", flush=True)
                inner = inner_vertices(s, t) if "ICT" in name else None
                for w, h in label_sizes if args.labels else ():
                    page = open_page(browser, html, (w, h))
                    hits = label_hits(page, args.labels, 5, inner)
                    extra = inner_clicks(page, args.labels, 9, inner) if inner else None
                    page.close()
                    if page.errors:
                        raise RuntimeError(f"{html}: page errors: {page.errors}")
                    rows.append((name, f"{w}x{h}", hits, extra))
        finally:
            browser.close()
    if rows:
        print()
        print("| pair | window | clicks where labels are | picked the vertex under the cursor "
              "| another vertex | taken by a label | nothing | on an unpickable part "
              "(label spots / random face clicks) |")
        print("|---|---|---|---|---|---|---|---|")
        for name, window, hits, extra in rows:
            inner = "" if extra is None else (
                f"{hits['inner']} / {extra['inner']} of {extra['picked']}")
            print(f"| {name} | {window} | {hits['positions']} | {hits['vertex']} | "
                  f"{hits['other vertex']} | {hits['label']} | {hits['nothing']} | {inner} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
