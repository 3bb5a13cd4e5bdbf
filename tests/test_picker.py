"""The marker picker page: built from arrays, then driven in headless Chromium."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from browser_util import OpenedPage, add_probe, clear_points, hover_text, hovered, wait_frames
from helpers import (
    DATA,
    DEMO,
    head_with_parts,
    icosphere,
    needs_data,
    plotly_array,
    random_rotation,
    write_obj_text,
)

from deftransfer import web
from deftransfer.arkit import landmark_order, marker_shortfall
from deftransfer.cli import main
from deftransfer.errors import MarkerError, MeshError
from deftransfer.io import read_markers, read_mesh, read_obj
from deftransfer.io.template import read_template
from deftransfer.mesh import Parts
from deftransfer.symmetry import mirror_symmetry
from deftransfer.web.picker import picker_parts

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
    # The points only: the pair numbers are the page's own labels (they take no click).
    marks = [t for t in fig["data"] if t["type"] == "scatter3d"]
    assert [t["mode"] for t in marks] == ["markers"] * 2 and all("text" not in t for t in marks)
    assert all(t["marker"]["opacity"] == 1 for t in marks)  # opaque: no transparency pass
    # A mesh that names no parts lists its connected pieces: here one.
    assert data["parts"]["source"] | {"of_triangle": None} == {
        "names": ["mesh"], "of_triangle": None, "kind": "piece", "pieces": [1],
        "triangles": [len(F)], "inner": [False]}
    assert data["parts"]["source"]["of_triangle"] == [0] * len(F)
    assert fig["layout"]["scene"]["domain"]["x"][1] <= fig["layout"]["scene2"]["domain"]["x"][0]


def test_page_without_symmetry_disables_the_mirror_button(coarse, tmp_path, capsys):
    """Meshes without a plane of mirror symmetry (the coarse body's head is to one side):
    the command says so and the page's mirror button is off."""
    assert main(["markers", str(coarse / "source.obj"), str(coarse / "target.obj"),
                 "--out", str(tmp_path)]) == 0
    assert "0 pairs loaded, no plane of symmetry on both meshes" in capsys.readouterr().out
    html = (tmp_path / "markers.html").read_text()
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


def head_like():
    """A "head" (a big sphere) with two "eyes" and a "tongue" inside it and an "ear"
    sticking out of it: (V, F, the piece each triangle is on: 0 head, 1-2 eyes, 3 tongue,
    4 ear)."""
    V, F = icosphere(2)
    pieces = [(V, 1.0, [0, 0, 0]), (V, 0.15, [0.4, 0.5, 0.3]), (V, 0.15, [-0.4, 0.5, 0.3]),
              (V, 0.3, [0, 0.2, -0.3]), (V, 0.3, [1.1, 0, 0])]
    Vs = np.vstack([P * r + c for P, r, c in pieces])
    Fs = np.vstack([F + k * len(V) for k in range(len(pieces))])
    return Vs, Fs, np.repeat(np.arange(len(pieces)), len(F))


def test_small_enclosed_parts_start_unpickable_in_any_frame():
    """Eyes and a tongue inside a head start unpickable, an ear sticking out does not,
    whether the parts are named or found as connected pieces, in any frame and units;
    a part that carries a marker stays pickable."""
    V, F, piece = head_like()
    names = ("head", "eye L", "eye R", "tongue", "ear")
    named = picker_parts(V, F, Parts(names, piece))
    assert named.names == list(names) and named.kind == "material"
    assert named.inner == [False, True, True, True, False]
    R = random_rotation(np.random.default_rng(2))
    pieces = picker_parts(7.0 * V @ R.T + [3, -2, 5], F)  # no names: largest first
    assert pieces.kind == "piece" and pieces.names[0] == "piece 1"
    assert sorted(pieces.inner) == sorted(named.inner)
    np.testing.assert_array_equal(pieces.inner[pieces.of_triangle[0]], False)  # the head
    marked = picker_parts(V, F, Parts(names, piece), marked=F[piece == 3][:1, 0])
    assert marked.inner == [False, True, True, False, False]
    # Parts of several pieces count them; one inner piece does not make the part inner.
    two = picker_parts(V, F, Parts(("head", "eyes", "rest"), np.array([0, 1, 1, 2, 2])[piece]))
    assert two.pieces == [1, 2, 2] and two.inner == [False, True, False]


@needs_data("ict-head/generic_neutral_mesh.obj")
def test_the_ict_heads_inner_parts_start_unpickable():
    """The whole ICT head: every part but the skin (face and back of the head) starts
    unpickable: its eyes, teeth, gums and tongue, lashes and eye fluids."""
    head = read_obj(DATA / "ict-head" / "generic_neutral_mesh.obj")
    parts = picker_parts(head.V, head.F, head.parts)
    assert [n for n, inner in zip(parts.names, parts.inner, strict=True) if not inner] == \
        ["M_Face", "M_BackHead"]
    assert parts.pieces[parts.names.index("M_Teeth")] == 32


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


@pytest.mark.parametrize("pairs", [[[3, 7]], [[3, 7], [12, 40], [0, 0]]])
def test_markers_command_takes_a_file_too_short_to_check(tmp_path, capsys, pairs):
    """A file just begun: one pair is too few to fit, so nothing is said; three are too
    few to check how the file reads, which a note says. The page starts from them."""
    given = tmp_path / "given.txt"
    given.write_text("".join(f"{s} {t}\n" for s, t in pairs))
    assert main(["markers", str(DEMO / "source.obj"), str(DEMO / "target.obj"),
                 "--markers", str(given), "--out", str(tmp_path / "o")]) == 0
    out, err = capsys.readouterr()
    assert f"markers: {len(pairs)} pair{'s' * (len(pairs) > 1)} loaded," in out
    if len(pairs) == 1:
        assert err == ""
    else:
        (line,) = err.splitlines()
        assert line.startswith(f"deftransfer: note: {given}: markers: too few pairs to check")
    assert payload((tmp_path / "o" / "markers.html").read_text(), "picker")["markers"] == pairs


# --------------------------------------------------------------------------------------
# In the browser: three pages, one open at a time (the tests of each follow each other in
# this file, so that each page opens once)

#: The rotation of a target exported Z-up (the coarse page's target is turned by it).
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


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


@pytest.fixture(scope="module")
def small_head(tmp_path_factory):
    """A small symmetric head with eyes and teeth inside it (OBJ groups)."""
    return head_with_parts(tmp_path_factory.mktemp("head") / "head.obj")


#: What the coarse page says about its files.
HINT, WARNING = "Save downloads markers.yml: move it to ./x", "look <1>-based"


@pytest.fixture(scope="module")
def picker_page(request, chromium, tmp_path_factory, coarse, small_head):
    """The picker page the test names (``on(name)``), opened, once it has drawn, with
    tests/browser/probe.js; closed when a test asks for the other one.

    ``coarse``: the coarse meshes with no pairs and no mirror maps, the target's file in
    another frame (Z-up: the page draws it turned back by ``frame``), a source name to
    escape, a save hint and a warning. ``demo``: what ``deftransfer markers`` writes for
    the demo and its markers (the mirror helper on). ``guided``: what ``deftransfer
    markers --template arkit`` writes for the small head with parts."""
    out = tmp_path_factory.mktemp(f"{request.param}-page")
    if request.param == "guided":
        assert main(["markers", "--template", "arkit", str(small_head), "--out", str(out),
                     "-q"]) == 0
    elif request.param == "coarse":
        source, target = read_obj(coarse / "source.obj"), read_obj(coarse / "target.obj")
        web.write_plotly_js(out)
        web.write_page(out / "markers.html", web.markers_html(
            V_source=source.V, F_source=source.F, V_target=target.V @ Z_UP.T,
            F_target=target.F, frame=Z_UP, source_name="a<b>.obj", save_hint=HINT,
            warnings=[WARNING]))
    else:
        assert main(["markers", str(DEMO / "source.obj"), str(DEMO / "target.obj"),
                     "--markers", str(DEMO / "markers.yml"), "--out", str(out), "-q"]) == 0
    width, height = WINDOWS[request.param]
    opened = OpenedPage(chromium, out / "markers.html", width=width, height=height,
                        timeout_ms=PATIENCE)
    opened.page.set_default_timeout(PATIENCE)
    ready(opened.page)
    yield opened
    opened.close()


#: Each page's window (CSS pixels). Every draw of a scene costs SwiftShader in proportion
#: to its pixels, so a page is no larger than its tests need: the coarse meshes need
#: 1200 x 700 for enough triangles large enough to aim inside (30 clear points, 15 of
#: them on the source's head); the demo's labels (24 and 26 of its 40, 15 needed) and
#: the guided target's clear points (80, 40 needed) hold at 960 x 560, which draws 0.64
#: of the pixels.
WINDOWS = {"coarse": (1200, 700), "demo": (960, 560), "guided": (960, 560)}

#: How long the browser tests wait for a page (ms): a machine shared by many jobs takes
#: far longer than a quiet one (a few seconds).
PATIENCE = 120_000


def ready(page) -> None:
    """Wait until the picker has drawn; load the probe."""
    settled(page)
    add_probe(page)
    wait_frames(page, 3)


def settled(page) -> None:
    """Wait until the picker's views are fitted and its labels placed (after a load, a
    resize or R)."""
    page.wait_for_function(f"() => {GD}.dataset.ready === '1'", timeout=PATIENCE)


@pytest.fixture
def picker(request, picker_page):
    """The picker page; afterwards what the test changed is undone (and the page is
    reloaded if that does not bring its pairs back), so no test sees another's pairs.
    After the last test on the page (it is closed then) nothing is undone."""
    page = picker_page.page
    start = rows(page)
    yield picker_page
    if not page_used_later(request):
        return
    for _ in range(100):
        if page.is_disabled("#undo"):
            break
        page.keyboard.press("Control+z")
    page.keyboard.press("Escape")
    page.mouse.move(1, 1)
    if rows(page) != start:
        page.reload()
        ready(page)


def page_used_later(request) -> bool:
    """Whether a test collected after this one opens the same picker page."""
    name = request.node.callspec.params["picker_page"]
    items = request.session.items
    later = items[items.index(request.node) + 1:]
    return any(getattr(item, "callspec", None) is not None
               and item.callspec.params.get("picker_page") == name for item in later)


def on(name: str):
    """Run the test on the picker page ``name`` (the ``picker`` fixture)."""
    return pytest.mark.parametrize("picker_page", [name], indirect=True)


def rows(page) -> list[str]:
    return page.evaluate("() => Array.from(document.querySelectorAll('#pairs li .pair'))"
                         ".map(e => e.textContent)")


@browser_only
@on("coarse")
@pytest.mark.parametrize(("scene", "trace"), [("scene", 0), ("scene2", 1)])
def test_hover_gives_the_nearest_corner_of_the_front_most_triangle(picker, coarse, scene,
                                                                   trace):
    opened = picker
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
    label = hover_text(page)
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


@browser_only
@on("coarse")
def test_click_pairs_edit_them_and_save(picker, tmp_path):
    opened = picker
    page = opened.page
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
    told = page.evaluate(f"() => [{GD}.data[2].hovertext, {GD}.data[3].hovertext]")
    assert told == [[f"{k}: {s} → {t}" for k, (s, t) in enumerate(expected)]] * 2
    for side in ("source", "target"):
        assert sorted(d["text"] for d in labels(page, side)) == ["0", "1", "2"]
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


@browser_only
@on("coarse")
def test_a_picked_source_pairs_with_a_target_vertex_that_has_a_marker(picker):
    """With a source vertex picked, a click on a target vertex's marker (it is in a pair
    already) adds the pair, which the list flags, instead of selecting the other pair."""
    opened = picker
    page = opened.page
    src = clear_points(page, "scene", 0, 2, seed=5)
    (tgt,) = clear_points(page, "scene2", 1, 1, seed=6)
    s0, s1, t = src[0][2]["vertex"], src[1][2]["vertex"], tgt[2]["vertex"]
    click_at(page, *src[0][:2], 0, s0)
    click_at(page, *tgt[:2], 1, t)
    assert rows(page) == [f"{s0} → {t}"]
    click_at(page, *src[1][:2], 0, s1)
    # On the marker's point: the vertex under it.
    x, y = page.evaluate("a => probe.vertexXY(...a)", ["scene2", 1, t])
    click_at(page, x, y, 1, t)
    assert rows(page) == [f"{s0} → {t} ⚠", f"{s1} → {t} ⚠"]
    assert f"pair 1 added; target v {t} is in pair 0 too" in page.inner_text("#status")
    # Without a picked end, Shift+click on a pair's point or label selects its pair.
    page.keyboard.down("Shift")
    click_at(page, x, y, 1, t)
    page.keyboard.up("Shift")
    assert re.search(r"pair [01] \(.*\) selected", page.inner_text("#status"))
    assert opened.errors == []


@browser_only
@on("coarse")
def test_a_hidden_part_is_not_pickable_and_the_pairs_stay(picker, tmp_path):
    """The coarse source's smaller piece (a head in front of a body): hidden, a click
    where it was picks the body or nothing, never the head; shown but unpickable, the
    same; its pair stays in the list and in the saved file."""
    page = picker.page
    n_body = len(icosphere(2)[0])
    on_head = [q for q in clear_points(page, "scene", 0, 30, seed=11) if q[2]["vertex"] >= n_body]
    assert len(on_head) >= 4
    (tgt,) = clear_points(page, "scene2", 1, 1, seed=6)
    click_at(page, *on_head[0][:2], 0, on_head[0][2]["vertex"])
    click_at(page, *tgt[:2], 1, tgt[2]["vertex"])
    pair = [on_head[0][2]["vertex"], tgt[2]["vertex"]]
    head = page.locator('.dt-part[data-side="source"]').nth(1)
    assert "piece 2" in head.inner_text()
    n_tris = page.evaluate(f"() => {GD}._fullData[0].i.length")
    for box in (".pick", ".show"):
        head.locator(box).uncheck()
        wait_frames(page, 3)
        for x, y, _ in on_head[1:]:
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.up()
            wait_frames(page, 2)
            m = re.search(r"source v (\d+)", page.inner_text("#status"))
            assert m is None or int(m.group(1)) < n_body, page.inner_text("#status")
            page.keyboard.press("Escape")
        head = page.locator('.dt-part[data-side="source"]').nth(1)
    assert page.evaluate(f"() => {GD}._fullData[0].i.length") == n_tris // 2
    assert rows(page) == [f"{pair[0]} → {pair[1]}"]
    with page.expect_download() as info:
        page.get_by_text("Save markers.yml").click()
    path = tmp_path / "hidden.yml"
    info.value.save_as(path)
    np.testing.assert_array_equal(read_markers(path), [pair])
    head.locator(".show").check()
    page.locator('.dt-part[data-side="source"]').nth(1).locator(".pick").check()
    wait_frames(page, 3)
    assert page.evaluate(f"() => {GD}._fullData[0].i.length") == n_tris
    assert picker.errors == []


@browser_only
@on("coarse")
def test_disabled_buttons_look_disabled(picker):
    """On a page with no pairs, Save and Mirror are disabled and drawn so (Save is not the
    blue primary); with a pair, Save is blue; Mirror stays off without a mirror plane."""
    page = picker.page
    look = """id => { const s = getComputedStyle(document.getElementById(id));
                      return [s.backgroundColor, s.color]; }"""
    assert page.is_disabled("#save") and page.is_disabled("#mirror")
    assert page.evaluate(look, "save") == page.evaluate(look, "undo") == \
        ["rgb(243, 244, 246)", "rgb(154, 160, 168)"]
    src = clear_points(page, "scene", 0, 1, seed=3)
    tgt = clear_points(page, "scene2", 1, 1, seed=4)
    click_at(page, *src[0][:2], 0, src[0][2]["vertex"])
    click_at(page, *tgt[0][:2], 1, tgt[0][2]["vertex"])
    assert not page.is_disabled("#save") and page.is_disabled("#mirror")
    assert page.evaluate(look, "save") == ["rgb(31, 95, 180)", "rgb(255, 255, 255)"]
    assert picker.errors == []


@browser_only
@on("coarse")
def test_names_hint_and_warnings_read_as_written(picker):
    page = picker.page
    assert page.inner_text("#warnings") == f"⚠ {WARNING}"
    assert page.inner_text("#hint") == HINT
    assert "a<b>.obj" in page.inner_text(".dt-titles")
    assert picker.errors == []


@browser_only
@on("coarse")
def test_without_symmetry_the_mirror_helper_is_off_and_says_why(picker):
    page = picker.page
    assert page.is_disabled("#mirror")
    for key in ("m", "Shift+M"):
        page.keyboard.press(key)
        assert "no plane of mirror symmetry was found" in page.inner_text("#status")
    assert picker.errors == []


def labels(page, side: str) -> list[dict]:
    """The pair labels drawn over a side's scene: pair index, text and box."""
    return page.evaluate("""side => Array.from(document.querySelectorAll(
        `#marker-labels .dt-label[data-side="${side}"]`)).map(e => {
            const r = e.getBoundingClientRect();
            return {pair: Number(e.dataset.pair), text: e.textContent,
                    box: [r.left, r.top, r.right, r.bottom],
                    opacity: Number(getComputedStyle(e).opacity)};
        })""", side)


@browser_only
@on("demo")
def test_a_click_on_a_label_picks_the_vertex_under_it(picker):
    """The 40 demo pairs' labels overlap none another and never take a click: a click on
    one picks the mesh's vertex under the cursor; Shift+click selects its pair; the
    label under the cursor shows the whole pair; L hides them."""
    opened = picker
    page = opened.page
    clicked, last = 0, None
    for side, scene, trace in (("source", "scene", 0), ("target", "scene2", 1)):
        drawn = labels(page, side)
        assert len(drawn) >= 15, drawn
        boxes = [d["box"] for d in drawn]
        assert not any(overlap(a, b) for j, a in enumerate(boxes) for b in boxes[j + 1:])
        assert max(d["opacity"] for d in drawn) - min(d["opacity"] for d in drawn) > 0.1
        over = 0
        spots = [(d, (d["box"][0] * (1 - f) + d["box"][2] * f, (d["box"][1] + d["box"][3]) / 2))
                 for d in drawn for f in (0.5, 0.25, 0.75)]
        for d, (x, y) in spots:
            if over and d["pair"] == last:
                continue
            best = page.evaluate("a => probe.frontCorner(...a)", [scene, trace, x, y])
            if best is None or best["cornerGap"] < 1 or best["margin"] < 0.5:
                continue  # off the mesh, or too near an edge to know the vertex
            last = d["pair"]
            page.mouse.move(x, y)
            assert page.evaluate("() => document.querySelector('.dt-label.hot').textContent") \
                == f"{d['pair']}: " + " → ".join(rows(page)[d["pair"]].split(" → "))
            page.mouse.down()
            page.mouse.up()
            wait_frames(page, 2)
            assert re.search(rf"\b{side} v {best['vertex']}\b", page.inner_text("#status")), \
                (d, best, page.inner_text("#status"))
            page.keyboard.press("Escape")
            over += 1
            if over == 6:
                break
        clicked += over
        if side == "target":  # Shift+click on the last one selects its pair
            page.keyboard.down("Shift")
            page.mouse.move(x, y)
            page.mouse.down()
            page.mouse.up()
            page.keyboard.up("Shift")
            assert f"pair {d['pair']} (" in page.inner_text("#status")
            page.keyboard.press("Escape")
    assert clicked >= 6
    page.keyboard.press("l")
    assert page.evaluate("() => getComputedStyle(document.getElementById('marker-labels'))"
                         ".display") == "none"
    assert page.get_attribute("#labels", "aria-pressed") == "false"
    page.keyboard.press("l")
    assert len(labels(page, "source")) >= 15
    assert opened.errors == []


@browser_only
@on("demo")
def test_loaded_markers_are_shown_and_mirrored(picker):
    M = read_markers(DEMO / "markers.yml")
    opened = picker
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
@on("demo")
def test_the_page_saves_what_read_markers_reads_back(picker, tmp_path):
    """What Save downloads (the page writes the YAML itself) reads back as the pairs the
    page was given."""
    M = read_markers(DEMO / "markers.yml")
    page = picker.page
    with page.expect_download() as info:
        page.keyboard.press("s")
    path = tmp_path / "saved.yml"
    info.value.save_as(path)
    np.testing.assert_array_equal(read_markers(path), M)
    text = path.read_text()
    assert text.startswith("# deftransfer markers: 0-based vertex indices, source first\n")
    assert f'  - "{M[1, 0]}:{M[1, 1]}"  # 1\n' in text
    assert f"saved {len(M)} pairs as markers.yml" in page.inner_text("#status")
    assert picker.errors == []


@browser_only
@on("demo")
def test_mirror_all_counts_in_words(picker):
    """Shift+M adds the mirror image of every pair that lacks one and counts them in
    words: "16 mirrored pairs added (40–55)"; once every pair has one, it says so; with
    one missing, "1 mirrored pair added (57)"."""
    page = picker.page
    before = len(rows(page))
    page.keyboard.press("Shift+M")
    m = re.search(r"(\d+) mirrored pairs added \((\d+)–(\d+)\): check them",
                  page.inner_text("#status"))
    assert m, page.inner_text("#status")
    n = int(m.group(1))
    assert n > 1 and (int(m.group(2)), int(m.group(3))) == (before, before + n - 1)
    assert len(rows(page)) == before + n
    # (the images' images: the demo's mirror map is not an exact involution)
    for _ in range(5):
        page.keyboard.press("Shift+M")
        if "every pair has its mirror image already" in page.inner_text("#status"):
            break
    else:
        raise AssertionError(page.inner_text("#status"))
    count = len(rows(page))
    page.keyboard.press("ArrowUp")  # selects the last pair, a mirror image: delete it
    page.keyboard.press("Delete")
    page.keyboard.press("Shift+M")
    assert f"1 mirrored pair added ({count - 1}): check them" in page.inner_text("#status")
    assert len(rows(page)) == count
    assert picker.errors == []


@browser_only
@on("demo")
def test_labels_hide_while_a_view_turns_and_follow_it(picker):
    """While a scene turns its labels are hidden; once it stands still they are placed
    again beside their points, where these are drawn now (R then fits the views again)."""
    page = picker.page
    # Each source label: its pair, its centre and how far that is from its point.
    placed = """() => Array.from(document.querySelectorAll(
        '#marker-labels .dt-label[data-side="source"]')).map(e => {
            const r = e.getBoundingClientRect(), k = Number(e.dataset.pair);
            const v = Number(document.querySelectorAll('#pairs li .pair')[k]
                .textContent.split(' ')[0]);
            const [x, y] = probe.vertexXY('scene', 0, v), cx = (r.left + r.right) / 2,
                  cy = (r.top + r.bottom) / 2;
            return [k, [cx, cy, Math.hypot(cx - x, cy - y)]];
        })"""
    page.evaluate("""() => {
        const overlay = document.getElementById('marker-labels');
        window.moving = [];  // the overlay's state at each change of its class
        new MutationObserver(() => moving.push(overlay.classList.contains('dt-moving')))
            .observe(overlay, {attributes: true, attributeFilter: ['class']});
    }""")
    before = dict(page.evaluate(placed))
    assert len(before) >= 15 and max(d for _, _, d in before.values()) < 40, before
    # The source's view turned 40 degrees about its up axis (as a drag turns it; plotly's
    # drag turns by an amount that depends on the timing of the mouse's events).
    page.evaluate(f"""() => {{
        const c = {GD}._fullLayout.scene.camera, a = 40 * Math.PI / 180;
        const [x, y] = [c.eye.x - c.center.x, c.eye.y - c.center.y];
        const eye = {{x: c.center.x + x * Math.cos(a) - y * Math.sin(a),
                      y: c.center.y + x * Math.sin(a) + y * Math.cos(a), z: c.eye.z}};
        return Plotly.relayout({GD}, {{'scene.camera': {{...c, eye}}}});
    }}""")
    # Hidden while it turned, shown again since: whenever this test gets to look.
    page.wait_for_function("() => moving.includes(true) && moving[moving.length - 1] === false")
    after = dict(page.evaluate(placed))
    assert len(after) >= 10 and max(d for _, _, d in after.values()) < 40, after
    moved = [np.hypot(after[k][0] - before[k][0], after[k][1] - before[k][1])
             for k in after.keys() & before.keys()]
    assert np.median(moved) > 5, moved  # they followed the turn
    page.keyboard.press("r")
    settled(page)
    assert picker.errors == []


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
@pytest.mark.parametrize(("width", "height"), [
    (1280, 800),
    (800, 700),
    (700, 600), (640, 800)])
@on("demo")
def test_layout_holds_in_narrow_windows(picker, width, height):
    """Nothing moves when the status changes, the scenes end above the footer (a compact
    one), titles and the toolbar do not overlap, each mesh and its axes' box are whole in
    its scene (a narrow window stacks the scenes), and R fits them again after a turn and
    a zoom. One page, resized for each window."""
    opened = picker
    page = opened.page
    page.keyboard.press("Escape")  # no pair selected: the status is short
    page.set_viewport_size({"width": width, "height": height})
    page.wait_for_function(f"""([w, h]) => {{
        const r = {GD}.getBoundingClientRect(), L = {GD}._fullLayout;
        return window.innerWidth === w && window.innerHeight === h
            && Math.abs(r.width - L.width) < 1 && Math.abs(r.height - L.height) < 1
            && {GD}.dataset.ready === '1';
    }}""", arg=[width, height])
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
    stacked = page.evaluate("() => document.querySelector('.dt-work')"
                            ".classList.contains('dt-stacked')")
    if width / height >= 1.5 or width / height <= 0.8:  # (between, as the meshes fit best)
        assert stacked == (width < height)
    assert (a[3] <= b[1]) == stacked  # the target's title under the source's
    assert after["footer"][3] - after["footer"][1] <= 30
    whole(after)
    # Turned and zoomed in: R fits the views again.
    page.mouse.move(width * 0.2, height * 0.5)
    page.mouse.down()
    page.mouse.move(width * 0.2 + 60, height * 0.5 + 20, steps=4)
    page.mouse.up()
    page.mouse.wheel(0, -600)
    wait_frames(page, 10)
    page.keyboard.press("r")
    settled(page)
    whole(page.evaluate(BOXES))
    assert opened.errors == []


def whole(boxes: dict) -> None:
    """Each mesh, and the box its axes' ticks are drawn beside, is inside its scene."""
    for m in boxes["meshes"]:
        x0, y0, x1, y1 = m["scene"]
        assert m["scene"][3] <= boxes["footer"][1] + 1
        assert x0 <= m["mesh"][0] and m["mesh"][2] <= x1 and y0 <= m["mesh"][1] \
            and m["mesh"][3] <= y1, m
        assert x0 + 10 <= m["axes"][0] and m["axes"][2] <= x1 - 10 \
            and y0 + 10 <= m["axes"][1] and m["axes"][3] <= y1 - 10, m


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


# --------------------------------------------------------------------------------------
# The guided flow: deftransfer markers --template arkit TARGET


def test_the_template_command_guides_through_the_templates_landmarks(small_head, tmp_path,
                                                                     capsys):
    """The page has the template as its source and its 68 landmarks to ask for, one side
    and the middle first on a symmetric target (the mirror helper is on), and says to run
    deftransfer arkit with the saved file."""
    out = tmp_path / "o"
    assert main(["markers", "--template", "arkit", str(small_head), "--out", str(out)]) == 0
    assert "mirror helper on, 68 template landmarks to place" in capsys.readouterr().out
    html = (out / "markers.html").read_text()
    data, fig = payload(html, "picker"), payload(html, "figure")
    head = read_template()
    assert data["guide"] == {"vertices": head.landmarks.tolist(),
                             "names": list(head.landmark_names),
                             "order": landmark_order(head.mesh.V, head.landmarks)}
    assert len(plotly_array(fig["data"][0]["x"])) == len(head.mesh.V)
    assert data["markers"] == [] and data["mirror"] is not None
    # The target's eyes and teeth (its groups) start shown but not pickable.
    assert data["parts"]["target"]["names"] == ["skin", "eye L", "eye R", "teeth"]
    assert data["parts"]["target"]["inner"] == [False, True, True, True]
    assert f"then run: deftransfer arkit {small_head} --markers {out.resolve()}" in html
    assert "<h1>Pick the template&#x27;s landmarks</h1>" in html


def test_the_template_command_takes_only_a_target(small_head, tmp_path, capsys):
    for argv, match in (
            (["--template", "arkit", str(small_head), str(small_head)],
             "the template is the source; give only the target"),
            ([str(small_head)], "give a source and a target mesh (or --template arkit"),
            (["--template", "cat", str(small_head)], "unknown template 'cat'")):
        assert main(["markers", *argv, "--out", str(tmp_path / "o")]) == 2
        (line,) = capsys.readouterr().err.splitlines()
        assert match in line, line
    assert not (tmp_path / "o").exists()
    with pytest.raises(MeshError, match="guide: the order must list each"):
        web.Guide([0, 1], ["a", "b"], [0, 0]).page_data(5)
    with pytest.raises(MeshError, match="guide: expected landmark vertices"):
        web.Guide([0, 9], ["a", "b"]).page_data(5)


def status(page) -> str:
    return page.inner_text("#status")


def click_target(page, x: float, y: float, vertex: int, count: int) -> None:
    """Click the target at (x, y), on ``vertex``, and wait for the list to hold ``count``
    pairs."""
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.up()
    page.wait_for_function("n => document.querySelectorAll('#pairs li').length === n", arg=count)
    assert rows(page)[-1].split(" → ")[1].split(" ")[0] == str(vertex)


@browser_only
@on("guided")
def test_guided_picking_places_the_68_with_two_skipped_and_the_mirror(picker, small_head,
                                                                     tmp_path):
    """The flow on a symmetric head with eyes and teeth: the page asks for each landmark's
    counterpart in turn (one side and the middle first); a click on the target places it,
    N skips one; Shift+M mirrors the placed ones onto the other side; the page then asks
    for the counterparts of the two skipped; a click on a target vertex in a pair already
    is flagged and undone; Save writes the 66 pairs, each named, that deftransfer arkit
    takes."""
    page = picker.page
    head = read_template()
    L, names = head.landmarks.tolist(), head.landmark_names
    order = landmark_order(head.mesh.V, head.landmarks)
    first = order[:39]  # the right side and the middle
    skipped = [first[5], first[25]]  # two on the right
    target_mirror = mirror_symmetry(read_mesh(small_head).V).mirror
    source_mirror = mirror_symmetry(head.mesh.V).mirror
    counterpart = {v: k for k, v in enumerate(L)}
    spots = iter(clear_points(page, "scene2", 1, 40, seed=21))
    placed: dict[int, int] = {}  # landmark -> target vertex
    expected: list[list[int]] = []
    assert page.is_visible("#skip") and page.is_visible("#landmarks")
    for k in first:
        assert status(page).startswith(f"Click the target's {names[k]} ({k + 1} of 68)"), \
            status(page)
        if k in skipped:
            page.keyboard.press("n")
            continue
        x, y, best = next(spots)
        click_target(page, x, y, best["vertex"], len(expected) + 1)
        placed[k] = best["vertex"]
        expected.append([L[k], best["vertex"]])
    assert rows(page) == [f"{s} → {t}" for s, t in expected]
    assert "37 of 68 placed, 2 skipped" in page.inner_text("#guide-count")
    assert "Shift+M mirrors the placed ones onto the other side" in status(page)
    page.keyboard.press("Shift+M")
    assert "27 mirrored pairs added (37–63): check them" in status(page)
    for k in first:  # in the order of the pairs
        j = counterpart[int(source_mirror[L[k]])]
        if k in placed and j != k:
            expected.append([L[j], int(target_mirror[placed[k]])])
    assert rows(page) == [f"{s} → {t}" + (" ⚠" if [t for _, t in expected].count(t) > 1
                                           else "") for s, t in expected]
    # Left: the counterparts of the two skipped, asked for in turn.
    page.keyboard.press("Escape")
    left = sorted(counterpart[int(source_mirror[L[k]])] for k in skipped)
    assert status(page).startswith(f"Click the target's {names[left[0]]} ({left[0] + 1} of 68)")
    # A target vertex that is in a pair already: placed, and flagged; undo asks again.
    x, y = page.evaluate("a => probe.vertexXY(...a)", ["scene2", 1, expected[0][1]])
    click_target(page, x, y, expected[0][1], len(expected) + 1)
    assert "is in pair 0 too" in status(page)
    assert rows(page)[-1].endswith("⚠") and rows(page)[0].endswith("⚠")
    page.keyboard.press("Control+z")
    assert status(page).startswith(f"undone: Click the target's {names[left[0]]}")
    used = {t for _, t in expected}
    fresh = (q for q in spots if q[2]["vertex"] not in used)
    for j in left:
        x, y, best = next(fresh)
        click_target(page, x, y, best["vertex"], len(expected) + 1)
        expected.append([L[j], best["vertex"]])
    assert status(page).startswith("66 of 68 placed, 2 skipped: click a skipped landmark")
    states = page.evaluate("() => Object.fromEntries(Array.from(document.querySelectorAll("
                           "'#landmarks li')).map(e => [e.dataset.landmark, e.className]))")
    assert sorted(int(k) for k, c in states.items() if c == "skipped") == sorted(skipped)
    assert page.is_disabled("#skip")
    # A skipped one's row asks for it again (and N skips it once more).
    page.locator(f'#landmarks li[data-landmark="{skipped[1]}"]').click()
    assert status(page).startswith(f"Click the target's {names[skipped[1]]}")
    page.keyboard.press("n")
    with page.expect_download() as info:
        page.keyboard.press("s")
    path = tmp_path / "guided.yml"
    info.value.save_as(path)
    M = read_markers(path)
    np.testing.assert_array_equal(M, expected)
    text = path.read_text()
    assert f'  - "{L[first[0]]}:{placed[first[0]]}"  # 0 {names[first[0]]} (landmark ' \
        f'{first[0] + 1})\n' in text
    assert "# source: the arkit template (26719 vertices)" in text
    assert marker_shortfall(M, V_template=head.mesh.V, landmarks=head.landmarks,
                            landmark_names=names, minimum=20) is None
    assert picker.errors == []
