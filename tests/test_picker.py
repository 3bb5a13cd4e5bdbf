"""The marker picker page: built from arrays, then driven in headless Chromium."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from browser_util import OpenedPage, wait_frames
from conftest import ROOT, icosphere, plotly_array, write_obj_text

from deftransfer import web
from deftransfer.cli import main
from deftransfer.errors import MarkerError, MeshError
from deftransfer.io import read_markers, read_obj
from deftransfer.symmetry import mirror_symmetry

DEMO = ROOT / "deftransfer" / "demo"
GD = "document.getElementById('deftransfer-plot')"
# Tests that drive Chromium (the browser fixture skips them without it).
browser_only = pytest.mark.browser


def payload(html: str, name: str) -> dict:
    """The ``figure`` or the ``picker`` part of the page's JSON blob."""
    m = re.search(r'<script type="application/json" id="deftransfer-data">(.*?)</script>', html,
                  re.S)
    return json.loads(m.group(1))[name]


# --------------------------------------------------------------------------------------
# The page as HTML


def test_page_embeds_meshes_markers_and_mirror_maps(sphere):
    V, F = sphere
    M = np.array([[1, 2], [5, 6]])
    html = web.markers_html(V_source=V, F_source=F, V_target=2 * V, F_target=F, markers=M,
                               mirror_source=np.arange(len(V)), mirror_target=np.arange(len(V)),
                               source_name="a<b>.obj", save_hint="put it in ./x")
    fig, data = payload(html, "figure"), payload(html, "picker")
    assert data["markers"] == M.tolist() and data["mirror"]["source"] == list(range(len(V)))
    meshes = [t for t in fig["data"] if t["type"] == "mesh3d"]
    assert [t["scene"] for t in meshes] == ["scene", "scene2"]
    # One colour per mesh: plotly then hovers vertices, not triangles.
    assert all("facecolor" not in t and "vertexcolor" not in t for t in meshes)
    assert "a&lt;b&gt;.obj" in html and "<b>.obj" not in html
    assert '<script src="plotly.min.js">' in html and "put it in ./x" in html
    # Pair numbers readable on small meshes (gl text of size 12 is 5-8 px tall).
    marks = [t for t in fig["data"] if t["type"] == "scatter3d"]
    assert [(t["textfont"]["size"], t["textfont"]["weight"]) for t in marks] == [(14, "bold")] * 2
    assert all(t["marker"]["opacity"] == 1 for t in marks)  # opaque: no transparency pass
    assert fig["layout"]["scene"]["domain"]["x"][1] <= fig["layout"]["scene2"]["domain"]["x"][0]


def test_page_without_symmetry_disables_the_mirror_button(sphere):
    V, F = sphere
    html = web.markers_html(V_source=V, F_source=F, V_target=V, F_target=F)
    assert payload(html, "picker")["mirror"] is None
    assert re.search(r'<button id="mirror"[^>]*disabled>', html)


def test_bad_arrays_are_reported(sphere):
    V, F = sphere
    with pytest.raises(MarkerError, match=r"markers\[1\]: target vertex 999 is out of range"):
        web.markers_html(V_source=V, F_source=F, V_target=V, F_target=F,
                            markers=np.array([[0, 0], [1, 999]]))
    with pytest.raises(MeshError, match="mirror_source"):
        web.markers_html(V_source=V, F_source=F, V_target=V, F_target=F,
                            mirror_source=np.arange(3), mirror_target=np.arange(len(V)))


def test_markers_command_writes_the_page_beside_plotly(tmp_path, capsys):
    assert main(["markers", str(DEMO / "source.obj"), str(DEMO / "target.obj"),
                 "--markers", str(DEMO / "markers.yml"), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "40 pairs loaded, mirror helper on" in out and str(tmp_path / "markers.html") in out
    assert (tmp_path / "plotly.min.js").is_file()
    data = payload((tmp_path / "markers.html").read_text(), "picker")
    np.testing.assert_array_equal(data["markers"], read_markers(DEMO / "markers.yml"))
    assert not (tmp_path / "markers.yml").exists()  # the page saves; the command does not


def test_markers_command_draws_a_z_up_target_turned_back_by_the_markers_fit(tmp_path):
    """With a marker file, the page draws the target in the source's frame, as the other
    pages do: the demo target written Z-up is drawn where the Y-up one is."""
    target = read_obj(DEMO / "target.obj")
    turn = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # x90: Y-up -> Z-up
    write_obj_text(tmp_path / "target-z-up.obj", target.V @ turn.T, target.F)
    pages = {}
    for name in ("target.obj", "target-z-up.obj"):
        folder = DEMO if name == "target.obj" else tmp_path
        out = tmp_path / f"out-{name}"
        assert main(["markers", str(DEMO / "source.obj"), str(folder / name), "--markers",
                     str(DEMO / "markers.yml"), "--out", str(out)]) == 0
        pages[name] = payload((out / "markers.html").read_text(), "figure")["data"][1]
    drawn, plain = pages["target-z-up.obj"], pages["target.obj"]
    for axis in "xyz":
        np.testing.assert_allclose(plotly_array(drawn[axis]), plotly_array(plain[axis]),
                                   atol=1e-4)
    assert "customdata" in drawn and "customdata" not in plain  # hover: the file's own


def test_markers_command_reports_a_bad_marker_file(tmp_path, capsys):
    bad = tmp_path / "m.txt"
    bad.write_text("0 99999\n")
    assert main(["markers", str(DEMO / "source.obj"), str(DEMO / "target.obj"),
                 "--markers", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "m.txt: markers[0]: target vertex 99999 is out of range" in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------
# In the browser

#: Where the meshes are drawn, from each scene's camera (window.probe; shared with
#: scripts/bench_picker.py): loaded into every picker page opened here.
PROBE = Path(__file__).resolve().parent / "browser" / "probe.js"

LISTEN = f"""() => {{
    window.__hovered = null;
    {GD}.on('plotly_hover', e => {{
        window.__hovered = {{curve: e.points[0].curveNumber, point: e.points[0].pointNumber}};
    }});
    {GD}.on('plotly_unhover', () => {{ window.__hovered = null; }});
}}"""



@pytest.fixture(scope="module")
def coarse(tmp_path_factory):
    """Meshes with triangles large enough on screen to aim inside them: a body with a
    head in front of part of it (so surfaces hide surfaces), and a stretched sphere."""
    d = tmp_path_factory.mktemp("coarse")
    V, F = icosphere(2)
    body = np.vstack([V * [0.8, 0.7, 1.4], V * 0.45 + [0.7, 0.3, 1.2]])
    write_obj_text(d / "source.obj", body, np.vstack([F, F + len(V)]))
    write_obj_text(d / "target.obj", V * [0.9, 1.0, 1.3] + [0, 1, 0], F)
    return d


def open_picker(chromium, tmp_path, *extra: str, meshes=DEMO) -> OpenedPage:
    """The page ``deftransfer markers`` writes for ``meshes``, opened."""
    out = tmp_path / "picker"
    assert main(["markers", str(meshes / "source.obj"), str(meshes / "target.obj"), *extra,
                 "--out", str(out), "-q"]) == 0
    return opened_picker(chromium, out / "markers.html")


def opened_picker(chromium, html) -> OpenedPage:
    """A picker page opened, once it has drawn, with the probe and a hover listener."""
    opened = OpenedPage(chromium, html, width=1200, height=700)
    opened.page.wait_for_function(f"() => {GD}.dataset.ready === '1'")
    opened.page.evaluate(LISTEN)
    opened.page.add_script_tag(path=PROBE)
    wait_frames(opened.page, 3)
    return opened


def hovered(page, x: float, y: float) -> dict | None:
    """Move the mouse to (x, y) and return what plotly reports hovering there."""
    page.mouse.move(x - 3, y - 3)
    page.evaluate("() => { window.__hovered = undefined; }")
    page.mouse.move(x, y)
    for _ in range(40):
        wait_frames(page, 1)
        h = page.evaluate("() => window.__hovered")
        if h is not None:
            return h
    return None


def clear_points(page, scene: str, trace: int, count: int, seed: int) -> list[tuple]:
    """Cursor positions whose front-most triangle and nearest corner are unambiguous
    (each at a different vertex)."""
    points = []
    for x, y in page.evaluate("a => probe.samples(...a)", [scene, trace, 10 * count, seed]):
        best = page.evaluate("a => probe.frontCorner(...a)", [scene, trace, x, y])
        if (best and best["margin"] > 2 and best["cornerGap"] > 2 and best["depthGap"] > 1e-4
                and all(p[2]["vertex"] != best["vertex"] for p in points)):
            points.append((x, y, best))
        if len(points) == count:
            break
    assert len(points) == count, "too few clear points to aim at"
    return points


#: The rotation of a target exported Z-up (the hover tests' target file is turned by it).
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


@pytest.fixture(scope="module")
def coarse_page(chromium, tmp_path_factory, coarse):
    """The picker of the coarse meshes, for tests that only hover (they change nothing),
    with the target's file in another frame (Z-up): the page draws it turned back by
    ``frame``, so it is seen as the other pages of the coarse meshes see it."""
    out = tmp_path_factory.mktemp("coarse-page")
    source, target = read_obj(coarse / "source.obj"), read_obj(coarse / "target.obj")
    web.write_plotly_js(out)
    web.write_page(out / "markers.html", web.markers_html(
        V_source=source.V, F_source=source.F, V_target=target.V @ Z_UP.T, F_target=target.F,
        frame=Z_UP))
    opened = opened_picker(chromium, out / "markers.html")
    yield opened
    opened.close()


@browser_only
@pytest.mark.parametrize(("scene", "trace"), [("scene", 0), ("scene2", 1)])
def test_hover_gives_the_nearest_corner_of_the_front_most_triangle(coarse_page, coarse, scene,
                                                                   trace):
    opened = coarse_page
    page = opened.page
    n = len(read_obj(coarse / ("source.obj" if trace == 0 else "target.obj")).V)
    points = clear_points(page, scene, trace, 16, seed=7 + trace)
    behind = 0
    for x, y, best in points:
        h = hovered(page, x, y)
        assert h == {"curve": trace, "point": best["vertex"]}, (x, y, best, h)
        assert best["vertex"] < n
        behind += best["depthGap"] < np.inf  # another surface lies behind this one
    assert behind > 0, "no sample had a surface behind it: the test proves nothing"
    label = page.evaluate("() => Array.from(document.querySelectorAll('.hovertext'))"
                          ".map(e => e.textContent).join(' ')")
    v = points[-1][2]["vertex"]
    number = r"(-?[\d.]+)"
    m = re.search(rf"{'source' if trace == 0 else 'target'} v {v}x {number}y {number}z {number}",
                  label)
    assert m, label
    # The file's own positions (the target's: in its frame, not as drawn).
    V = read_obj(coarse / "source.obj").V if trace == 0 else \
        read_obj(coarse / "target.obj").V @ Z_UP.T
    np.testing.assert_allclose([float(g) for g in m.groups()], V[v], atol=1e-3)
    assert ("drawn turned into the source's frame" in label) == (trace == 1), label
    assert page.evaluate("() => getComputedStyle(document.getElementById('ring')).display")\
        == "block"
    assert opened.errors == []


def click_at(page, x: float, y: float, trace: int, vertex: int) -> None:
    assert hovered(page, x, y) == {"curve": trace, "point": vertex}
    page.mouse.down()
    page.mouse.up()
    wait_frames(page, 2)


def rows(page) -> list[str]:
    return page.evaluate("() => Array.from(document.querySelectorAll('#pairs li .pair'))"
                         ".map(e => e.textContent)")


@browser_only
def test_click_pairs_edit_them_and_save(chromium, tmp_path, coarse):
    opened = open_picker(chromium, tmp_path, meshes=coarse)
    page = opened.page
    try:
        src = clear_points(page, "scene", 0, 4, seed=3)
        tgt = clear_points(page, "scene2", 1, 4, seed=4)
        expected = []
        for k in range(3):
            # Either order: source first for pairs 0 and 2, target first for pair 1.
            if k == 1:
                click_at(page, *tgt[k][:2], 1, tgt[k][2]["vertex"])
                click_at(page, *src[k][:2], 0, src[k][2]["vertex"])
            else:
                click_at(page, *src[k][:2], 0, src[k][2]["vertex"])
                assert "picked: now click its target vertex" in page.inner_text("#status")
                click_at(page, *tgt[k][:2], 1, tgt[k][2]["vertex"])
            expected.append([src[k][2]["vertex"], tgt[k][2]["vertex"]])
        assert rows(page) == [f"{s} → {t}" for s, t in expected]
        labels = page.evaluate(f"() => [{GD}.data[2].text, {GD}.data[3].text]")
        assert labels == [["0", "1", "2"]] * 2
        # Select pair 1 in the list and re-pick its target.
        page.locator("#pairs li").nth(1).click()
        assert "pair 1" in page.inner_text("#status")
        click_at(page, *tgt[3][:2], 1, tgt[3][2]["vertex"])
        expected[1][1] = tgt[3][2]["vertex"]
        # Select pair 0 with the keyboard and delete it; undo brings it back; delete again.
        page.keyboard.press("ArrowDown")
        page.keyboard.press("Delete")
        assert rows(page) == [f"{s} → {t}" for s, t in expected[1:]]
        page.keyboard.press("Control+z")
        assert len(rows(page)) == 3
        page.locator("#pairs li").nth(0).click()
        page.keyboard.press("Delete")
        expected = expected[1:]
        with page.expect_download() as info:
            page.get_by_text("Save markers.yml").click()
        download = info.value
        assert download.suggested_filename == "markers.yml"
        path = tmp_path / "saved.yml"
        download.save_as(path)
        np.testing.assert_array_equal(read_markers(path), expected)
        assert "0-based vertex indices, source first" in path.read_text()
        assert "move it to" in page.inner_text("#hint")
        assert opened.errors == []
    finally:
        opened.close()


@browser_only
def test_a_picked_source_pairs_with_a_target_vertex_that_has_a_marker(chromium, tmp_path,
                                                                      coarse):
    """With a source vertex picked, a click on a target vertex's marker (it is in a pair
    already) adds the pair, which the list flags, instead of selecting the other pair."""
    opened = open_picker(chromium, tmp_path, meshes=coarse)
    page = opened.page
    try:
        src = clear_points(page, "scene", 0, 2, seed=5)
        (tgt,) = clear_points(page, "scene2", 1, 1, seed=6)
        s0, s1, t = src[0][2]["vertex"], src[1][2]["vertex"], tgt[2]["vertex"]
        click_at(page, *src[0][:2], 0, s0)
        click_at(page, *tgt[:2], 1, t)
        assert rows(page) == [f"{s0} → {t}"]
        click_at(page, *src[1][:2], 0, s1)
        # On the marker's point: pair 0's label is what is under the cursor.
        x, y = page.evaluate("a => probe.vertexXY(...a)", ["scene2", 1, t])
        click_at(page, x, y, 3, 0)
        assert rows(page) == [f"{s0} → {t} ⚠", f"{s1} → {t} ⚠"]
        assert f"pair 1 added; target v {t} is in pair 0 too" in page.inner_text("#status")
        # Without a picked end, a click on a label selects its pair.
        click_at(page, x, y, 3, 0)
        assert "pair 0" in page.inner_text("#status") and "selected" in page.inner_text("#status")
        assert opened.errors == []
    finally:
        opened.close()


@pytest.fixture(scope="module")
def demo_page(chromium, tmp_path_factory):
    """The picker of the demo with its markers: the layout test resizes it, the loaded
    markers' test adds at most a mirrored pair (neither depends on the other's changes)."""
    opened = open_picker(chromium, tmp_path_factory.mktemp("demo-page"), "--markers",
                         str(DEMO / "markers.yml"))
    yield opened
    opened.close()


@browser_only
def test_loaded_markers_are_shown_and_mirrored(demo_page):
    M = read_markers(DEMO / "markers.yml")
    opened = demo_page
    page = opened.page
    assert rows(page)[:3] == [f"{s} → {t}" for s, t in M[:3].tolist()]
    assert len(rows(page)) == len(M)
    Vs = read_obj(DEMO / "source.obj").V
    xyz = page.evaluate(f"() => [{GD}.data[2].x, {GD}.data[2].y, {GD}.data[2].z]")
    # Plot axes (x, y, z) show data (z, x, y).
    np.testing.assert_allclose(np.array(xyz).T, Vs[M[:, 0]][:, [2, 0, 1]], atol=1e-5)
    # The mirror helper proposes the symmetric pair of the selected one.
    k = 5
    page.locator("#pairs li").nth(k).click()
    page.keyboard.press("m")
    s_mirror = mirror_symmetry(Vs).mirror[M[k, 0]]
    t_mirror = mirror_symmetry(read_obj(DEMO / "target.obj").V).mirror[M[k, 1]]
    already = [j for j, (s, _) in enumerate(M.tolist()) if s == s_mirror]
    if already:
        assert f"already in pair {already[0]}" in page.inner_text("#status")
    else:
        assert rows(page)[-1] == f"{s_mirror} → {t_mirror}"
    assert opened.errors == []


@browser_only
def test_the_page_saves_what_read_markers_reads_back(chromium, tmp_path):
    """What Save downloads (the page writes the YAML itself) reads back as the same pairs."""
    M = np.array([[3, 7], [12, 40], [0, 0]])
    given = tmp_path / "given.txt"
    given.write_text("".join(f"{s} {t}\n" for s, t in M))
    opened = open_picker(chromium, tmp_path, "--markers", str(given))
    page = opened.page
    try:
        with page.expect_download() as info:
            page.keyboard.press("s")
        path = tmp_path / "saved.yml"
        info.value.save_as(path)
        np.testing.assert_array_equal(read_markers(path), M)
        text = path.read_text()
        assert text.startswith("# deftransfer markers: 0-based vertex indices, source first\n")
        assert '  - "12:40"  # 1\n' in text
        assert "saved 3 pairs as markers.yml" in page.inner_text("#status")
        assert opened.errors == []
    finally:
        opened.close()


@browser_only
def test_mirror_all_counts_in_words(chromium, tmp_path):
    """Shift+M on one pair with no mirror image yet: "1 mirrored pair added (1)"."""
    Vs = read_obj(DEMO / "source.obj").V
    mirror = mirror_symmetry(Vs).mirror
    M = read_markers(DEMO / "markers.yml")
    s, t = next((s, t) for s, t in M.tolist() if mirror[s] != s)
    one = tmp_path / "one.txt"
    one.write_text(f"{s} {t}\n")
    opened = open_picker(chromium, tmp_path, "--markers", str(one))
    page = opened.page
    try:
        page.keyboard.press("Shift+M")
        assert "1 mirrored pair added (1): check them" in page.inner_text("#status")
        assert len(rows(page)) == 2
        assert opened.errors == []
    finally:
        opened.close()


def test_a_loaded_file_with_a_mistake_is_flagged_on_the_page_and_stderr(tmp_path, capsys):
    one = tmp_path / "one.txt"
    M = read_markers(DEMO / "markers.yml") + 1
    M = M[(M[:, 0] < len(read_obj(DEMO / "source.obj").V))
          & (M[:, 1] < len(read_obj(DEMO / "target.obj").V))]
    one.write_text("".join(f"{s} {t}\n" for s, t in M))
    assert main(["markers", str(DEMO / "source.obj"), str(DEMO / "target.obj"),
                 "--markers", str(one), "--out", str(tmp_path / "o")]) == 0
    assert "look 1-based" in capsys.readouterr().err
    html = (tmp_path / "o" / "markers.html").read_text()
    assert '<div id="warnings"><div>⚠ ' in html and "look 1-based" in html


def test_markers_command_replaces_its_page_but_not_a_users_file(tmp_path, capsys):
    args = ["markers", str(DEMO / "source.obj"), str(DEMO / "target.obj"), "--out",
            str(tmp_path), "-q"]
    assert main(args) == 0 and main(args) == 0  # a rerun replaces its own page
    page = (tmp_path / "markers.html").read_text()
    assert '<meta name="generator" content="deftransfer">' in page
    (tmp_path / "markers.html").write_text("my notes")
    assert main(args) == 2
    assert "markers.html" in capsys.readouterr().err
    assert (tmp_path / "markers.html").read_text() == "my notes"


# What the layout test measures: boxes of the page's parts, and each mesh's box on screen.
BOXES = f"""() => {{
    const box = el => {{ const r = el.getBoundingClientRect();
                         return [r.left, r.top, r.right, r.bottom]; }};
    const gd = {GD};
    return {{plot: box(gd), footer: box(document.querySelector('footer')),
             titles: Array.from(document.querySelectorAll('.dt-title')).map(box),
             modebar: Array.from(gd.querySelectorAll('.modebar')).map(box),
             meshes: [['scene', 0], ['scene2', 1]].map(([s, t]) => probe.boxes(s, t))}};
}}"""


def overlap(a, b) -> bool:
    return a[0] < b[2] - 1 and b[0] < a[2] - 1 and a[1] < b[3] - 1 and b[1] < a[3] - 1


@browser_only
@pytest.mark.parametrize(("width", "height"), [(1280, 800), (900, 600), (640, 800)])
def test_layout_holds_in_narrow_windows(demo_page, width, height):
    """Nothing moves when the status changes, the scenes end above the footer, titles and
    the toolbar do not overlap, each mesh is whole in its scene (a narrow window stacks
    the scenes). One page, resized for each window."""
    opened = demo_page
    page = opened.page
    page.keyboard.press("Escape")  # no pair selected: the status is short
    page.set_viewport_size({"width": width, "height": height})
    page.wait_for_function(f"""([w, h]) => {{
        const r = {GD}.getBoundingClientRect(), L = {GD}._fullLayout;
        return window.innerWidth === w && window.innerHeight === h
            && Math.abs(r.width - L.width) < 1 && Math.abs(r.height - L.height) < 1;
    }}""", arg=[width, height])
    wait_frames(page, 8)
    page.mouse.move(width * 0.3, height * 0.5)  # shows plotly's toolbar
    assert "selected" not in page.inner_text("#status")
    before = page.evaluate(BOXES)
    page.locator("#pairs li").nth(3).click()  # the longest status message
    assert "selected: click a vertex to move that end" in page.inner_text("#status")
    wait_frames(page, 3)
    after = page.evaluate(BOXES)
    assert after["plot"] == before["plot"] and after["titles"] == before["titles"]
    assert after["plot"][3] <= after["footer"][1] + 1
    (a, b), bar = after["titles"], after["modebar"]
    assert not overlap(a, b) and not any(overlap(t, m) for t in (a, b) for m in bar)
    stacked = width < 700
    assert (a[3] <= b[1]) == stacked  # the target's title under the source's
    for m in after["meshes"]:
        x0, y0, x1, y1 = m["scene"]
        assert m["scene"][3] <= after["footer"][1] + 1
        assert x0 <= m["mesh"][0] and m["mesh"][2] <= x1 and y0 <= m["mesh"][1] \
            and m["mesh"][3] <= y1, m
    assert opened.errors == []
