"""The HTML previews in headless Chromium: they load offline, draw with WebGL, hover, play.

Each kind of page is opened once in the suite, with every option it has (here the pose,
correspondence, animation and index pages; the picker's in test_picker, the blendshape
page's in test_browser_blendshapes), and every test that opens one asserts it logged no
error: a syntax error in a static script would stop the page and show there."""

from __future__ import annotations

import re

import numpy as np
import pytest
from browser_util import (
    OpenedPage,
    add_probe,
    clear_points,
    hover_text,
    hovered,
    missing_reason,
    pixels,
    wait_frames,
)
from helpers import icosphere

from deftransfer import web

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(missing_reason() is not None, reason=f"browser tests: {missing_reason()}"),
]

#: The window a page opens in (CSS pixels): SwiftShader's cost of a draw follows its
#: pixels, so 720 x 450 (0.64 of the pixels of 900 x 560), except where the hover test
#: aims inside the correspondence's triangles, which needs them larger.
WINDOW = (720, 450)
WINDOWS = {"correspondence.html": (900, 560)}
GD = "document.getElementById('deftransfer-plot')"
#: The rest-pose rotation of a target exported Z-up (the pages draw it turned back).
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A results folder written the way the pipeline writes one, from small meshes, with a
    target exported Z-up (the pages draw it turned back; hovering gives its file's
    coordinates), markers, the fit distance, the worst markers and the poses' frame rate;
    and ``bare/``, a page without plotly.min.js beside it."""
    out = tmp_path_factory.mktemp("site")
    Vs, Fs = icosphere(3)
    Vt, Ft = icosphere(3)
    Vs = Vs * [0.35, 0.8, 1.0] + [0, 1, 0]
    Vt = Vt * [0.45, 0.9, 1.2] + [0, 1.1, 0]
    P = 3
    t = np.linspace(0, 1, P)[:, None, None]
    S = Vs[None] * (1 + 0.3 * t)
    T = Vt[None] * (1 + 0.3 * t)
    names = [f"pose-{k}" for k in range(P)]
    keep = Vt[Ft].mean(1)[:, 1] < 1.6  # the top of the target stays unpaired
    pairs = np.stack([np.flatnonzero(keep), np.flatnonzero(keep)], 1)
    V_def = (Vs - Vs.mean(0)) / np.ptp(Vs, 0) * np.ptp(Vt, 0) + Vt.mean(0)
    markers = np.array([[0, 0], [100, 120]])
    web.write_plotly_js(out)
    pages = {
        "reference.html": web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt @ Z_UP.T,
                                        F_target=Ft, title="Reference pair", markers=markers,
                                        frame=Z_UP),
        "correspondence.html": web.correspondence_html(
            V_source_deformed=V_def @ Z_UP.T, F_source=Fs, V_target=Vt @ Z_UP.T, F_target=Ft,
            pairs=pairs, markers=markers, similarity="scale 1.2",
            target_distance=np.linspace(0, 0.03, len(Vt)),
            worst_markers=[(1, 100, 120, 0.02)], frame=Z_UP),
        "animation.html": web.animation_html(F_source=Fs, F_target=Ft, source_frames=S,
                                             target_frames=T @ Z_UP.T, names=names, fps=12,
                                             frame=Z_UP),
    }
    links = [("Reference pair", "reference.html"), ("Correspondence", "correspondence.html"),
             ("Animation", "animation.html")]
    pages["index.html"] = web.index_html(title="Results", links=links, summary="3 poses")
    for name, html in pages.items():
        web.write_page(out / name, html)
    (out / "bare").mkdir()  # a page without its plotly.min.js (and without the options)
    web.write_page(out / "bare" / "correspondence.html", web.correspondence_html(
        V_source_deformed=V_def, F_source=Fs, V_target=Vt, F_target=Ft, pairs=pairs,
        markers=markers))
    return {"dir": out, "Vt": Vt @ Z_UP.T, "V_def": V_def @ Z_UP.T, "names": names}


@pytest.fixture(scope="module")
def opened(request, chromium, site):
    """The site's page named by the test's parameter (``on(name)``), opened. The tests of
    a page follow each other in this file; the page is closed when a test asks for
    another, so each page opens once, one at a time, in a reused tab (a new tab costs
    twice as much)."""
    width, height = WINDOWS.get(request.param, WINDOW)
    page = OpenedPage(chromium, site["dir"] / request.param, width=width, height=height)
    yield page
    page.close()


def on(name: str):
    """Run the test on the site's page ``name`` (the ``opened`` fixture)."""
    return pytest.mark.parametrize("opened", [name], indirect=True)


def mask_target(px: np.ndarray) -> np.ndarray:
    """Pixels of the orange target (any shade): red well above blue."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (r > b + 45) & (r > 60) & (g > b)


def mask_source(px: np.ndarray) -> np.ndarray:
    """Pixels of the blue-grey source: blue well above red."""
    r, b = px[..., 0], px[..., 2]
    return (b > r + 25) & (b > 60)


def mask_magenta(px: np.ndarray) -> np.ndarray:
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (r > 90) & (b > 90) & (g < 25) & (np.abs(r - b) < 40)


def assert_draws_with_webgl(opened: OpenedPage) -> None:
    """The page drew its meshes with WebGL, in its plot, and logged no error."""
    info = opened.page.evaluate(f"""() => {{
        const gd = {GD};
        const canvases = Array.from(gd.querySelectorAll('canvas'));
        const gl = canvases.map(c => c.getContext('webgl') || c.getContext('experimental-webgl'));
        const scene = gd._fullLayout.scene._scene;
        return {{
            canvases: canvases.length,
            webgl: gl.filter(g => g && !g.isContextLost()).length,
            sceneCanvasInPlot: gd.contains(scene.glplot.canvas),
            meshes: gd._fullData.filter(t => t.type === 'mesh3d').length,
        }};
    }}""")
    assert info["canvases"] >= 1 and info["webgl"] >= 1, info
    assert info["sceneCanvasInPlot"] and info["meshes"] >= 2
    px = pixels(opened.page)
    colours = np.unique(px.reshape(-1, 3), axis=0)
    assert len(colours) > 200, "the screenshot looks blank"
    assert mask_target(px).mean() > 0.01, "no target mesh pixels"
    assert opened.errors == []


@on("reference.html")
def test_pose_page_draws_with_webgl_and_no_errors(opened):
    assert_draws_with_webgl(opened)


@on("reference.html")
def test_pose_page_shows_source_left_of_target(opened):
    px = pixels(opened.page)
    src, tgt = mask_source(px), mask_target(px)
    assert src.mean() > 0.01 and tgt.mean() > 0.01
    cols = np.arange(px.shape[1])
    src_x = (src.sum(0) * cols).sum() / src.sum()
    tgt_x = (tgt.sum(0) * cols).sum() / tgt.sum()
    assert src_x < px.shape[1] / 2 < tgt_x


@on("reference.html")
def test_hover_shows_the_vertex_index_and_position(opened, site):
    """The label gives the vertex's position in its file (the target's, in its own frame)."""
    page = opened.page
    px = pixels(page)
    ys, xs = np.nonzero(mask_target(px))
    order = np.argsort(np.hypot(ys - ys.mean(), xs - xs.mean()))
    text = ""
    for k in order[:: max(1, len(order) // 15)][:15]:
        page.mouse.move(float(xs[k]), float(ys[k]), steps=2)
        wait_frames(page, 2)
        text = hover_text(page)
        if "target v" in text:
            break
    page.mouse.move(1, 1)
    m = re.search(r"target v (\d+)x (-?[\d.]+)y (-?[\d.]+)z (-?[\d.]+)", text)
    assert m, f"no target hover label: {text!r}"
    v = int(m.group(1))
    np.testing.assert_allclose([float(m.group(i)) for i in (2, 3, 4)], site["Vt"][v],
                               atol=1.5e-4)
    assert opened.errors == []


@on("correspondence.html")
def test_correspondence_page_draws_with_webgl_and_no_errors(opened):
    assert_draws_with_webgl(opened)


@on("correspondence.html")
def test_correspondence_hover_shows_true_vertex_indices(opened, site):
    """Hovering a vertex names that vertex (plotly reports triangles on meshes coloured per
    face) and its position in its file, on both meshes: aimed at clear corners of
    triangles, worked out from the scene's camera (probe.js)."""
    page = opened.page
    add_probe(page)
    pattern = re.compile(r"(target|deformed source) v (\d+)x (-?[\d.]+)y (-?[\d.]+)z (-?[\d.]+)")
    for trace, name, count in ((0, "target", 8), (2, "deformed source", 4)):
        truth = site["Vt" if name == "target" else "V_def"]
        for x, y, best in clear_points(page, "scene", trace, count, seed=3 + trace):
            v = best["vertex"]
            assert hovered(page, x, y) == {"curve": trace, "point": v}, (x, y, best)
            m = pattern.search(hover_text(page))
            assert m and m.group(1) == name and int(m.group(2)) == v, (v, hover_text(page))
            np.testing.assert_allclose([float(m.group(i)) for i in (3, 4, 5)], truth[v],
                                       atol=1.5e-4)
    page.mouse.move(1, 1)
    assert opened.errors == []


@on("correspondence.html")
def test_correspondence_highlights_unpaired_triangles_and_toggles_overlay(opened):
    """The buttons switch between side by side, the overlay and the fit distance."""
    page = opened.page
    side = pixels(page)
    assert mask_magenta(side).sum() > 100, "no unpaired (magenta) target triangles drawn"

    def shown() -> dict[str, bool]:
        visible = page.evaluate(f"() => {GD}.data.map(t => t.visible !== false)")
        names = page.evaluate(f"() => {GD}.data.map(t => t.name)")
        return dict(zip(names, visible, strict=True))

    page.get_by_text("Overlay", exact=True).click()
    wait_frames(page, 3)
    assert shown()["deformed source (overlay)"] and not shown()["deformed source"]
    over = pixels(page)
    assert np.abs(over - side).sum(-1).astype(bool).mean() > 0.05, "the view did not change"
    page.get_by_text("Fit distance", exact=True).click()
    wait_frames(page, 3)
    now = shown()
    assert now["target (fit distance)"] and not now["target"] and now["deformed source"]
    page.get_by_text("Side by side", exact=True).click()
    wait_frames(page, 3)
    assert page.evaluate(f"() => {GD}.data[2].visible") is True
    assert not shown()["target (fit distance)"]
    assert opened.errors == []


@on("animation.html")
def test_animation_page_draws_with_webgl_and_no_errors(opened):
    assert_draws_with_webgl(opened)


@on("animation.html")
def test_animation_has_a_frame_per_pose_and_plays(opened, site):
    page = opened.page
    frames = page.evaluate(f"() => {GD}._transitionData._frames.map(f => f.name)")
    assert frames == site["names"]
    x0 = page.evaluate(f"() => Array.from({GD}._fullData[1].x.slice(0, 5))")
    page.uncheck("#deftransfer-loop")  # play once (a loop could be back at the start)
    page.get_by_text("Play").click()
    page.wait_for_function(f"() => {GD}._fullLayout.sliders[0].active > 0", timeout=10_000)
    page.get_by_text("Pause").click()
    x1 = page.evaluate(f"() => Array.from({GD}._fullData[1].x.slice(0, 5))")
    assert not np.allclose(x0, x1), "the target did not move"
    assert opened.errors == []


@on("animation.html")
def test_animation_speed_box_sets_the_rate_and_loops(opened, site):
    """The box starts at the poses' frame rate; a new rate sets the frame duration."""
    page = opened.page
    assert page.input_value("#deftransfer-fps") == "12"
    page.evaluate(f"""() => {{
        window.__frames = [];
        {GD}.on('plotly_animatingframe', e => window.__frames.push(
            [e.name, performance.now()]));
    }}""")
    page.fill("#deftransfer-fps", "8")
    page.dispatch_event("#deftransfer-fps", "change")
    duration = page.evaluate(f"() => {GD}.layout.updatemenus[0].buttons[0].args[1].frame.duration")
    assert duration == pytest.approx(125)
    page.check("#deftransfer-loop")
    page.get_by_text("Play").click()
    # Three poses at 8 fps: a loop takes 0.375 s; wait for the first pose to come round again.
    page.wait_for_function("() => window.__frames.filter(f => f[0] === 'pose-0').length >= 2",
                           timeout=15_000)
    page.get_by_text("Pause").click()
    frames = page.evaluate("() => window.__frames")
    order = [site["names"].index(f[0]) for f in frames]
    pairs = list(zip(order[:-1], order[1:], strict=True))
    assert (len(site["names"]) - 1, 0) in pairs, order  # after the last pose, the first
    steps = [b[1] - a[1] for a, b, (i, j) in zip(frames[:-1], frames[1:], pairs, strict=True)
             if j == i + 1]
    assert steps and np.median(steps) >= 125 * 0.9, steps  # not faster than asked
    assert opened.errors == []


@on("index.html")
def test_index_links_reach_the_pages(opened, site):
    hrefs = opened.page.evaluate("() => Array.from(document.querySelectorAll('a'))"
                                 ".map(a => a.getAttribute('href'))")
    assert hrefs == ["reference.html", "correspondence.html", "animation.html"]
    assert all((site["dir"] / h).is_file() for h in hrefs)
    opened.page.get_by_text("Animation").click()
    opened.page.wait_for_url("**/animation.html", wait_until="commit")
    assert opened.errors == []


@on("bare/correspondence.html")
def test_page_without_plotly_js_says_what_is_missing(opened):
    assert "needs plotly.min.js" in opened.page.inner_text("body")
    assert any("Plotly is not defined" in e for e in opened.errors)
