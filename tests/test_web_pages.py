"""The HTML previews, read back without a browser: structure, data, hover, size, determinism."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import icosphere
from helpers import plotly_array as array

from deftransfer import web
from deftransfer.errors import CorrespondenceError, MarkerError, MeshError, OutputError, PoseError

# Plot axes show data (z, x, y): see deftransfer.web.figures.
PLOT_OF_DATA = {"x": "y", "y": "z", "z": "x"}


# --------------------------------------------------------------------------------------
# Reading a page back


def blob(html: str) -> dict:
    """The one JSON blob a page hands its scripts (the figure, config, page data)."""
    m = re.search(r'<script type="application/json" id="deftransfer-data">(.*?)</script>', html,
                  re.S)
    return json.loads(m.group(1))


def figure(html: str) -> dict:
    """The data, layout and frames a page hands to plotly.js."""
    fig = blob(html)["figure"]
    return {"data": fig["data"], "layout": fig["layout"], "frames": fig.get("frames", [])}


def data_positions(trace: dict) -> np.ndarray:
    """The (n, 3) positions a trace draws, in data axis order (x, y, z)."""
    return np.stack([array(trace[PLOT_OF_DATA[c]]) for c in "xyz"], axis=1)


def hover_text(trace: dict, index: int) -> str:
    """What plotly shows when hovering point ``index``: the template filled in."""

    def fill(m: re.Match) -> str:
        name, column, decimals = m.group(1), m.group(2), m.group(3)
        if name == "pointNumber":
            return str(index)
        value = array(trace[name])[index]
        if column is not None:
            value = value[int(column)]
        return f"{float(value):.{decimals}f}" if decimals else str(value)

    template = trace["hovertemplate"].replace("<extra></extra>", "")
    return re.sub(r"%\{(\w+)(?:\[(\d)\])?(?::\.(\d+)f)?\}", fill, template)


def hover_position(text: str) -> np.ndarray:
    return np.array([float(re.search(rf"{c} (-?[\d.]+)", text).group(1)) for c in "xyz"])


def traces(fig: dict, name: str) -> dict:
    (trace,) = [t for t in fig["data"] if t["name"] == name]
    return trace


# --------------------------------------------------------------------------------------
# Meshes


def body(V: np.ndarray, scale=(0.35, 0.8, 1.0), offset=(0.0, 1.0, 0.0)) -> np.ndarray:
    """An animal-like ellipsoid: Y up, long along z."""
    return V * np.array(scale) + np.array(offset)


@pytest.fixture(scope="module")
def meshes():
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vs = body(Vs)
    Vt = body(Vt, (0.4, 0.9, 1.2), (0.1, 1.2, -0.3))
    return Vs, Fs, Vt, Ft


@pytest.fixture(scope="module")
def corr(meshes):
    Vs, Fs, Vt, Ft = meshes
    # Each target triangle paired with the source triangle nearest its centroid, except
    # a band of target triangles (y above a level) left unpaired.
    cs = Vs[Fs].mean(1)
    ct = Vt[Ft].mean(1)
    scaled = (ct - Vt.mean(0)) / np.ptp(Vt, 0) * np.ptp(Vs, 0) + Vs.mean(0)
    nearest = np.argmin(((scaled[:, None] - cs[None]) ** 2).sum(-1), axis=1)
    keep = ct[:, 1] < 1.8
    pairs = np.stack([nearest[keep], np.flatnonzero(keep)], axis=1)
    V_def = (Vs - Vs.mean(0)) / np.ptp(Vs, 0) * np.ptp(Vt, 0) + Vt.mean(0)
    markers = np.array([[0, 0], [5, 17], [11, 40]])
    return dict(V_source_deformed=V_def, F_source=Fs, V_target=Vt, F_target=Ft, pairs=pairs,
                markers=markers), keep


@pytest.fixture(scope="module")
def poses(meshes):
    Vs, Fs, Vt, Ft = meshes
    P = 4
    t = np.linspace(0, 1, P)[:, None, None]
    S = Vs[None] * (1 + 0.2 * t) + t * np.array([0, 0, 0.5])
    T = Vt[None] * (1 + 0.3 * t) - t * np.array([0, 0.2, 0])
    return S, T, [f"pose-{k}" for k in range(P)]


@pytest.fixture(scope="module")
def pages(meshes, corr, poses):
    Vs, Fs, Vt, Ft = meshes
    S, T, names = poses
    return {
        "correspondence": web.correspondence_html(**corr[0]),
        "pose": web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                 title="Reference pair"),
        "animation": web.animation_html(F_source=Fs, F_target=Ft, source_frames=S,
                                           target_frames=T, names=names),
    }


PLOT_PAGES = ["correspondence", "pose", "animation"]


# --------------------------------------------------------------------------------------
# Every page


@pytest.mark.parametrize("page", PLOT_PAGES)
def test_page_loads_plotly_from_its_folder_only(pages, page):
    html = pages[page]
    assert html.startswith("<!DOCTYPE html>")
    assert '<meta charset="utf-8">' in html
    assert re.findall(r"<script[^>]*\bsrc=\"([^\"]*)\"", html) == ["plotly.min.js"]
    # base64 has no ':' so a URL cannot hide in the data
    assert "https://" not in html and "http://" not in html
    assert 'id="deftransfer-plot"' in html


@pytest.mark.parametrize("page", PLOT_PAGES)
def test_every_mesh_hover_shows_vertex_index_and_true_position(pages, page, meshes, corr,
                                                               poses):
    fig = figure(pages[page])
    Vs, Fs, Vt, Ft = meshes
    truth = {
        "pose": {"source": Vs, "target": Vt},
        "correspondence": {"target": Vt, "deformed source": corr[0]["V_source_deformed"],
                           "deformed source (overlay)": corr[0]["V_source_deformed"]},
        "animation": {"target": poses[1][0]},
    }[page]
    _assert_hover_shows(fig, truth)


def _assert_hover_shows(fig: dict, truth: dict) -> None:
    """Every mesh's hover gives the vertex index, and the positions ``truth`` has by name."""
    meshes_seen = [t for t in fig["data"] if t["type"] == "mesh3d"]
    assert len(meshes_seen) >= 2
    for trace in meshes_seen:
        assert "%{pointNumber}" in trace["hovertemplate"]
        n = len(array(trace["x"]))
        for v in (0, n // 2, n - 1):
            text = hover_text(trace, v)
            assert re.search(rf"\bv {v}<br>", text), text
            if trace["name"] in truth:
                tol = 10.0 ** -(int(re.search(r"\.(\d+)f", trace["hovertemplate"]).group(1)))
                np.testing.assert_allclose(hover_position(text), truth[trace["name"]][v],
                                           atol=tol)


def test_animation_source_hover_says_how_far_it_is_shifted(pages, poses):
    fig = figure(pages["animation"])
    src = traces(fig, "source")
    text = hover_text(src, 3)
    shift = float(re.search(r"shifted by ([-+][\d.]+) in ([xyz])", text).group(1))
    axis = "xyz".index(re.search(r"shifted by [-+][\d.]+ in ([xyz])", text).group(1))
    expected = poses[0][0][3].copy()
    expected[axis] += shift
    np.testing.assert_allclose(hover_position(text), expected, atol=2e-4)


@pytest.mark.parametrize("page", PLOT_PAGES)
def test_pages_are_deterministic(pages, page, meshes, corr, poses):
    Vs, Fs, Vt, Ft = meshes
    S, T, names = poses
    again = {
        "correspondence": lambda: web.correspondence_html(**corr[0]),
        "pose": lambda: web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                         title="Reference pair"),
        "animation": lambda: web.animation_html(F_source=Fs, F_target=Ft, source_frames=S,
                                                   target_frames=T, names=names),
    }[page]()
    assert again == pages[page]


def test_every_kind_of_figure_is_what_plotly_validates(meshes, corr, poses, monkeypatch):
    """The figures are written without plotly.py's validators (figure_dict): each kind
    of page holds the figure they make, property for property (and they accept it: a
    property plotly does not know would raise here)."""
    from deftransfer.web import templates

    Vs, Fs, Vt, Ft = meshes
    S, T, names = poses
    kinds = {
        "correspondence": lambda: web.correspondence_html(**corr[0]),
        "pose": lambda: web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                      title="Reference pair", markers=corr[0]["markers"]),
        "animation": lambda: web.animation_html(F_source=Fs, F_target=Ft, source_frames=S,
                                                target_frames=T, names=names, fps=12),
        "blendshapes": lambda: web.blendshapes_html(V_target=Vt, F_target=Ft, shapes=T,
                                                    names=names, title="Shapes"),
        "markers": lambda: web.markers_html(V_source=Vs, F_source=Fs, V_target=Vt,
                                            F_target=Ft, markers=corr[0]["markers"]),
    }
    plain = {kind: blob(make()) for kind, make in kinds.items()}
    monkeypatch.setattr(templates, "VALIDATE", True)
    for kind, make in kinds.items():
        assert blob(make()) == plain[kind], kind


@pytest.mark.parametrize("page", PLOT_PAGES)
def test_scene_is_equal_aspect_with_y_up_and_shaded(pages, page):
    fig = figure(pages[page])
    scene = fig["layout"]["scene"]
    # plot z shows data y (turntable rotation keeps plot z up)
    assert scene["camera"]["up"] == {"x": 0, "y": 0, "z": 1}
    assert scene["dragmode"] == "turntable"
    assert [scene[a + "axis"]["title"]["text"] for a in "xyz"] == ["z", "x", "y"]
    if scene["aspectmode"] == "manual":
        ranges = np.array([scene[a + "axis"]["range"] for a in "xyz"])
        ratio = np.array([scene["aspectratio"][a] for a in "xyz"])
        np.testing.assert_allclose(ratio / np.ptp(ranges, axis=1), ratio[0] / np.ptp(ranges[0]))
    else:
        assert scene["aspectmode"] == "data"
    eye = np.array([scene["camera"]["eye"][a] for a in "xyz"])
    # a side view from slightly above: mostly horizontal
    assert 0 < eye[2] < 0.5 * np.linalg.norm(eye[:2])
    for t in fig["data"]:
        if t["type"] == "mesh3d":
            assert t["flatshading"] is False
            assert t["lighting"]["diffuse"] > 0.3 and t["lighting"]["ambient"] < 0.6


def test_pose_page_puts_source_beside_target_with_a_gap(pages, meshes):
    fig = figure(pages["pose"])
    Vs, Fs, Vt, Ft = meshes
    src, tgt = traces(fig, "source"), traces(fig, "target")
    np.testing.assert_array_equal(data_positions(tgt), Vt.astype(np.float32))
    shown = data_positions(src)
    delta = shown - Vs.astype(np.float32)
    # shifted along z only (the longer horizontal axis), by one constant
    np.testing.assert_allclose(delta[:, :2], 0)
    assert np.ptp(delta[:, 2]) < 1e-5
    lo_s, hi_s = shown[:, 2].min(), shown[:, 2].max()
    lo_t, hi_t = Vt[:, 2].min(), Vt[:, 2].max()
    assert hi_t < lo_s or hi_s < lo_t, "the meshes overlap"
    gap = max(lo_s - hi_t, lo_t - hi_s)
    assert 0.05 * np.ptp(Vt[:, 2]) < gap < 0.5 * np.ptp(Vt[:, 2])
    # the faces are the given ones, stored compactly
    np.testing.assert_array_equal(np.stack([array(src[c]) for c in "ijk"], 1), Fs)
    assert src["i"]["dtype"] == "u2" and src["x"]["dtype"] == "f4"


def test_wide_meshes_are_laid_out_along_x(meshes):
    Vs, Fs, Vt, Ft = meshes
    Vs, Vt = Vs[:, [2, 1, 0]], Vt[:, [2, 1, 0]]  # now long along x
    fig = figure(web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, title="t"))
    delta = data_positions(traces(fig, "source")) - Vs.astype(np.float32)
    np.testing.assert_allclose(delta[:, 1:], 0)
    assert np.abs(delta[:, 0]).min() > np.ptp(Vs[:, 0])
    # the source is drawn to the left: at smaller x, seen from +z
    assert delta[0, 0] < 0
    eye = figure(web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                  title="t"))["layout"]["scene"]["camera"]["eye"]
    assert abs(eye["x"]) > abs(eye["y"])  # plot x = data z: looking along data z


# --------------------------------------------------------------------------------------
# Correspondence


def test_unmatched_target_triangles_get_the_highlight_colour(pages, corr):
    fig = figure(pages["correspondence"])
    keep = corr[1]
    Ft = corr[0]["F_target"]
    # Per vertex (so that hover picks vertices): every corner of an unmatched triangle
    # is in the highlight colour, and no vertex whose triangles are all matched is.
    target = traces(fig, "target")
    assert "facecolor" not in target
    colors = np.array(target["vertexcolor"])
    assert len(colors) == len(corr[0]["V_target"])
    assert (colors[Ft[~keep].ravel()] == web.UNMATCHED_COLOR).all()
    clean = np.setdiff1d(Ft[keep].ravel(), Ft[~keep].ravel())
    assert len(clean) and (colors[clean] != web.UNMATCHED_COLOR).all()
    note = fig["layout"]["annotations"][0]["text"]
    assert web.UNMATCHED_COLOR in note
    assert f"{int((~keep).sum()):,} of {len(keep):,}" in note


def test_corresponding_triangles_share_a_colour(corr):
    kw = corr[0]
    src, tgt, unmatched = web.correspondence_colors(
        V_source_deformed=kw["V_source_deformed"], F_source=kw["F_source"],
        F_target=kw["F_target"], pairs=kw["pairs"])
    # a target triangle with a single partner takes exactly its colour
    t_of = {}
    for s, t in kw["pairs"]:
        t_of.setdefault(t, []).append(s)
    single = [(t, ss[0]) for t, ss in t_of.items() if len(ss) == 1]
    assert single
    for t, s in single:
        assert tgt[t] == src[s]
    # colours follow position: the red channel grows with the centroid's x
    c = kw["V_source_deformed"][kw["F_source"]].mean(1)
    red = np.array([int(h[1:3], 16) for h in src])
    assert red[np.argmax(c[:, 0])] > 200 and red[np.argmin(c[:, 0])] < 70
    assert np.corrcoef(red, c[:, 0])[0, 1] > 0.99


def test_mean_colour_of_several_partners():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 1.0]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    src, tgt, unmatched = web.correspondence_colors(
        V_source_deformed=V, F_source=F, F_target=F[:1], pairs=np.array([[0, 0], [1, 0]]))
    def rgb(h):
        return np.array([int(h[i:i + 2], 16) for i in (1, 3, 5)])

    # (the hex strings are rounded, so the mean may differ by one step)
    assert np.abs(rgb(tgt[0]) - (rgb(src[0]) + rgb(src[1])) / 2).max() <= 1
    assert tgt[0] not in src
    assert not unmatched.any()


def test_side_by_side_and_overlay_toggle(pages, corr):
    fig = figure(pages["correspondence"])
    names = [t["name"] for t in fig["data"]]
    (menu,) = fig["layout"]["updatemenus"]
    side, over = menu["buttons"]
    assert (side["label"], over["label"]) == ("Side by side", "Overlay")
    vis_side = side["args"][0]["visible"]
    vis_over = over["args"][0]["visible"]
    assert len(vis_side) == len(vis_over) == len(names)
    shown = dict(zip(names, vis_side, strict=True))
    assert shown["target"] and shown["deformed source"] and not shown["deformed source (overlay)"]
    shown = dict(zip(names, vis_over, strict=True))
    assert shown["target"] and shown["deformed source (overlay)"] and not shown["deformed source"]
    # the initial state is side by side
    assert [t.get("visible", True) for t in fig["data"]] == vis_side
    # the overlay copy is where the deformed source really is: on the target
    overlay = data_positions(traces(fig, "deformed source (overlay)"))
    np.testing.assert_allclose(overlay, corr[0]["V_source_deformed"], atol=1e-5)


def test_markers_are_labelled_on_both_meshes(pages, corr):
    fig = figure(pages["correspondence"])
    kw = corr[0]
    labels = [f"{k}: {s}→{t}" for k, (s, t) in enumerate(kw["markers"])]
    tgt = traces(fig, "target markers")
    src = traces(fig, "source markers")
    assert tgt["text"] == labels and src["text"] == labels
    assert tgt["hovertext"] == labels and src["hovertext"] == labels
    assert "markers+text" in tgt["mode"]
    np.testing.assert_allclose(data_positions(tgt), kw["V_target"][kw["markers"][:, 1]],
                               atol=1e-6)
    for trace, V, col in ((tgt, kw["V_target"], 1), (src, kw["V_source_deformed"], 0)):
        text = hover_text(trace, 2)
        assert "marker 2: 11→40" in text
        np.testing.assert_allclose(hover_position(text), V[kw["markers"][2, col]], atol=1e-3)


def test_many_markers_are_labelled_by_index_with_the_full_label_on_hover(corr):
    kw = corr[0]
    markers = np.stack([np.arange(40), np.arange(40) + 3], 1)
    fig = figure(web.correspondence_html(**dict(kw, markers=markers)))
    tgt = traces(fig, "target markers")
    assert tgt["text"] == [str(k) for k in range(40)]
    assert tgt["hovertext"][7] == "7: 7→10"
    assert "marker 7: 7→10" in hover_text(tgt, 7)


def test_reference_page_can_show_the_markers(meshes):
    Vs, Fs, Vt, Ft = meshes
    markers = np.array([[3, 30], [7, 70]])
    fig = figure(web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                  title="Reference pair", markers=markers))
    src, tgt = traces(fig, "source markers"), traces(fig, "target markers")
    assert src["text"] == tgt["text"] == ["0: 3→30", "1: 7→70"]
    np.testing.assert_allclose(hover_position(hover_text(src, 1)), Vs[7], atol=1e-3)
    np.testing.assert_allclose(hover_position(hover_text(tgt, 1)), Vt[70], atol=1e-3)
    # the source markers sit on the drawn (shifted) source
    drawn = data_positions(traces(fig, "source"))
    np.testing.assert_allclose(data_positions(src), drawn[[3, 7]], atol=1e-6)
    with pytest.raises(MarkerError, match=r"markers\[0\]: source vertex 999"):
        web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, title="t",
                         markers=np.array([[999, 0]]))


def test_flat_meshes_get_a_sensible_scene():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 2], [1, 0, 2.0]])  # the y = 0 plane
    F = np.array([[0, 1, 2], [1, 3, 2]])
    for html in (web.pose_html(V_source=V, F_source=F, V_target=V, F_target=F, title="t"),
                 web.animation_html(F_source=F, F_target=F, source_frames=V[None],
                                       target_frames=V[None], names=["a"])):
        scene = figure(html)["layout"]["scene"]
        eye = np.array([scene["camera"]["eye"][a] for a in "xyz"])
        assert np.isfinite(eye).all() and 0.5 < np.linalg.norm(eye) < 30
        if "aspectratio" in scene:
            ratio = np.array([scene["aspectratio"][a] for a in "xyz"])
            assert np.isfinite(ratio).all() and ratio.max() < 100


def test_correspondence_without_markers(corr):
    kw = dict(corr[0], markers=np.zeros((0, 2), np.int64))
    fig = figure(web.correspondence_html(**kw))
    assert traces(fig, "target markers")["text"] == []


# --------------------------------------------------------------------------------------
# Animation


def test_animation_has_one_frame_per_pose_with_positions_only(pages, poses):
    S, T, names = poses
    fig = figure(pages["animation"])
    frames = fig["frames"]
    assert [f["name"] for f in frames] == names
    steps = fig["layout"]["sliders"][0]["steps"]
    assert [s["label"] for s in steps] == names
    assert [s["args"][0] for s in steps] == [[n] for n in names]
    shift = None
    for k, frame in enumerate(frames):
        assert frame["traces"] == [0, 1]
        for entry in frame["data"]:
            assert set(entry) <= {"type", "x", "y", "z"}
        np.testing.assert_array_equal(data_positions(frame["data"][1]), T[k].astype(np.float32))
        d = data_positions(frame["data"][0]) - S[k].astype(np.float32)
        shift = d[0] if shift is None else shift
        np.testing.assert_allclose(d, np.broadcast_to(shift, d.shape), atol=1e-5)
    # the first frame is what is drawn before playing
    for trace, entry in zip(fig["data"], frames[0]["data"], strict=True):
        for c in "xyz":
            np.testing.assert_array_equal(array(trace[c]), array(entry[c]))
    play, pause = fig["layout"]["updatemenus"][0]["buttons"]
    assert play["method"] == pause["method"] == "animate"
    assert play["args"][0] is None and play["args"][1]["frame"]["redraw"] is True


def test_animation_axes_are_fixed_and_cover_every_frame(pages):
    fig = figure(pages["animation"])
    scene = fig["layout"]["scene"]
    for a in "xyz":
        assert scene[a + "axis"]["autorange"] is False
        lo, hi = scene[a + "axis"]["range"]
        for frame in fig["frames"]:
            for entry in frame["data"]:
                v = array(entry[a])
                assert lo < v.min() and v.max() < hi


def test_repeated_pose_names_get_unique_frames(meshes, poses):
    Vs, Fs, Vt, Ft = meshes
    S, T, _ = poses
    fig = figure(web.animation_html(F_source=Fs, F_target=Ft, source_frames=S[:3],
                                       target_frames=T[:3], names=["a", "a", "b"]))
    assert [f["name"] for f in fig["frames"]] == ["a", "a #2", "b"]


# --------------------------------------------------------------------------------------
# Size


def test_pages_store_arrays_compactly(meshes):
    Vs, Fs = icosphere(4)
    html = web.pose_html(V_source=Vs, F_source=Fs, V_target=Vs, F_target=Fs, title="t")
    n, m = len(Vs), len(Fs)
    # base64 of float32 positions (+ the source's true coordinate) and uint16 faces
    data = 2 * (4 / 3) * (12 * n + 6 * m) + (4 / 3) * 4 * n
    assert len(html) < data + 20_000
    # plotly's escaping of '/' in base64 is undone
    bdata = re.findall(r'"bdata":"([^"]*)"', html)
    assert bdata and not any("\\" in b for b in bdata)
    assert any("/" in b for b in bdata)
    fig = figure(html)
    for t in fig["data"]:
        assert t["x"]["dtype"] == "f4" and t["i"]["dtype"] == "u2"
        assert "text" not in t and "hovertext" not in t


def test_large_meshes_use_32_bit_faces():
    rng = np.random.default_rng(0)
    V = rng.random((70_000, 3))
    F = np.array([[0, 1, 69_999], [2, 69_998, 5]])
    fig = figure(web.pose_html(V_source=V, F_source=F, V_target=V, F_target=F, title="t"))
    t = traces(fig, "target")
    assert t["i"]["dtype"] == "u4"
    np.testing.assert_array_equal(np.stack([array(t[c]) for c in "ijk"], 1), F)


def uv_sphere(rows: int, scale) -> tuple[np.ndarray, np.ndarray]:
    th, ph = np.meshgrid(np.linspace(0.02, np.pi - 0.02, rows),
                         np.linspace(0, 2 * np.pi, 2 * rows, endpoint=False), indexing="ij")
    V = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1)
    V = V.reshape(-1, 3) * np.asarray(scale)
    cols = 2 * rows
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols), indexing="ij")
    a, b = i * cols + j, i * cols + (j + 1) % cols
    c, d = a + cols, b + cols
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                        np.stack([b, c, d], -1).reshape(-1, 3)])
    return V, F


def test_a_full_job_fits_the_size_budget():
    """Camel-sized target (22k vertices), horse-sized source (8.4k), 10 poses: <= 25 MB."""
    Vt, Ft = uv_sphere(105, (0.3, 1.0, 1.2))
    Vs, Fs = uv_sphere(65, (0.25, 0.9, 1.0))
    assert len(Vt) > 22_000 and len(Vs) > 8_400
    rng = np.random.default_rng(1)
    P = 10
    S = np.stack([Vs * (1 + 0.03 * k) for k in range(P)])
    T = np.stack([Vt * (1 + 0.03 * k) for k in range(P)])
    names = [f"pose-{k:02d}" for k in range(P)]
    pairs = np.stack([rng.integers(0, len(Fs), len(Ft)), np.arange(len(Ft))], 1)
    markers = np.stack([rng.integers(0, len(Vs), 100), rng.integers(0, len(Vt), 100)], 1)
    pages = [web.correspondence_html(V_source_deformed=Vs, F_source=Fs, V_target=Vt,
                                        F_target=Ft, pairs=pairs, markers=markers),
             web.animation_html(F_source=Fs, F_target=Ft, source_frames=S,
                                   target_frames=T, names=names),
             web.index_html(title="results", links=[(n, n + ".html") for n in names])]
    # the reference pair is one more pose page
    pages += [web.pose_html(V_source=S[k], F_source=Fs, V_target=T[k], F_target=Ft,
                               title=names[k]) for k in range(P)]
    pages.append(web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                  title="Reference pair"))
    from plotly.offline import get_plotlyjs

    total = sum(len(p.encode()) for p in pages) + len(get_plotlyjs().encode())
    assert total <= 25e6, f"{total / 1e6:.1f} MB"


# --------------------------------------------------------------------------------------
# Index page and files


def test_index_page_links_in_order_and_escapes():
    page = web.index_html(
        title="Results <1>",
        links=[("Reference pair", "reference.html"), ("a<b & c", "pose a.html")],
        summary="3 poses\ntarget 10 vertices\n\nsecond",
    )
    assert "<title>Results &lt;1&gt;</title>" in page
    assert re.findall(r'<a href="([^"]*)">([^<]*)</a>', page) == [
        ("reference.html", "Reference pair"), ("pose a.html", "a&lt;b &amp; c")]
    assert "<p>3 poses<br>target 10 vertices</p>" in page and "<p>second</p>" in page
    assert "<script" not in page and "<link" not in page and "http" not in page


def test_write_plotly_js_writes_once(tmp_path):
    from plotly.offline import get_plotlyjs

    path = web.write_plotly_js(tmp_path / "out")
    assert path == tmp_path / "out" / "plotly.min.js"
    assert path.read_bytes() == get_plotlyjs().encode()
    before = path.stat()
    assert web.write_plotly_js(tmp_path / "out") == path
    after = path.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    path.write_bytes(b"stale")
    web.write_plotly_js(tmp_path / "out")
    assert path.read_bytes() == get_plotlyjs().encode()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["plotly.min.js"]


def test_write_page_is_atomic_and_reports_bad_folders(tmp_path):
    web.write_page(tmp_path / "a" / "index.html", "<p>hi</p>")
    assert (tmp_path / "a" / "index.html").read_text() == "<p>hi</p>"
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="file"):
        web.write_page(tmp_path / "file" / "page.html", "x")
    with pytest.raises(OutputError):
        web.write_plotly_js(tmp_path / "file")


def test_importing_web_does_not_import_plotly():
    code = "import sys, deftransfer.web; print('plotly' in sys.modules)"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True)
    assert out.stdout.strip() == "False"


# --------------------------------------------------------------------------------------
# Bad input


def test_bad_arrays_are_reported(meshes, corr, poses):
    Vs, Fs, Vt, Ft = meshes
    with pytest.raises(MeshError, match=r"F_target: vertex index 642 is out of range \(the mesh "
                                         r"has 642 vertices"):
        web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft + 1, title="t")
    with pytest.raises(MeshError, match=r"V_source: expected an \(n, 3\) array"):
        web.pose_html(V_source=Vs[:, :2], F_source=Fs, V_target=Vt, F_target=Ft, title="t")
    with pytest.raises(MeshError, match="finite"):
        bad = Vs.copy()
        bad[3, 1] = np.nan
        web.pose_html(V_source=bad, F_source=Fs, V_target=Vt, F_target=Ft, title="t")
    kw = corr[0]
    with pytest.raises(MarkerError, match=r"markers\[1\]: target vertex 9999 is out of range"):
        web.correspondence_html(**dict(kw, markers=np.array([[0, 0], [1, 9999]])))
    with pytest.raises(CorrespondenceError, match=r"pairs\[0\]: source triangle -1"):
        web.correspondence_html(**dict(kw, pairs=np.array([[-1, 0]])))
    S, T, names = poses
    with pytest.raises(PoseError, match="4 source frames, 4 target frames and 3 names"):
        web.animation_html(F_source=Fs, F_target=Ft, source_frames=S, target_frames=T,
                              names=names[:3])
    with pytest.raises(PoseError, match=r"expected \(P, n, 3\) arrays"):
        web.animation_html(F_source=Fs, F_target=Ft, source_frames=S[0], target_frames=T,
                              names=names)


def test_correspondence_page_names_the_similarity(corr):
    fig = figure(web.correspondence_html(**corr[0], similarity="scale 1.7, rotation <90> deg"))
    assert "target = source × scale 1.7, rotation &lt;90&gt; deg" in fig["layout"]["title"]["text"]


def test_fit_distance_view_is_a_heat_map_with_a_legend(corr):
    kw = corr[0]
    d = np.linspace(0, 0.04, len(kw["V_target"]))
    worst = [(2, 11, 40, 0.231), (0, 0, 0, 0.05)]
    fig = figure(web.correspondence_html(**kw, target_distance=d, worst_markers=worst))
    heat = traces(fig, "target (fit distance)")
    np.testing.assert_allclose(array(heat["intensity"]), 100 * d, rtol=1e-6)
    assert heat["showscale"] and "% of target size" in heat["colorbar"]["title"]["text"]
    assert heat["cmin"] == 0 and heat["cmax"] >= np.percentile(100 * d, 99) - 1e-6
    assert "fit distance %{customdata:.2f} %" in heat["hovertemplate"]
    (menu,) = fig["layout"]["updatemenus"]
    assert [b["label"] for b in menu["buttons"]] == ["Side by side", "Overlay", "Fit distance"]
    names = [t["name"] for t in fig["data"]]
    for button in menu["buttons"]:
        shown = dict(zip(names, button["args"][0]["visible"], strict=True))
        assert shown["target (fit distance)"] == (button["label"] == "Fit distance")
        assert shown["target"] != shown["target (fit distance)"]
    assert [t.get("visible", True) for t in fig["data"]] == menu["buttons"][0]["args"][0]["visible"]
    note = fig["layout"]["annotations"][0]["text"]
    assert "worst rest-pose fit" in note and "2: 11→40 23.1 %" in note
    with pytest.raises(MeshError, match="target_distance"):
        web.correspondence_html(**kw, target_distance=d[:3])


def test_vertex_colours_follow_the_face_colours(corr):
    kw = corr[0]
    src_f, tgt_f, unmatched = web.correspondence_colors(
        V_source_deformed=kw["V_source_deformed"], F_source=kw["F_source"],
        F_target=kw["F_target"], pairs=kw["pairs"])
    src_v, tgt_v = web.correspondence_vertex_colors(
        V_source_deformed=kw["V_source_deformed"], F_source=kw["F_source"],
        n_target=len(kw["V_target"]), F_target=kw["F_target"], pairs=kw["pairs"])

    def rgb(colors):
        return np.array([[int(h[i:i + 2], 16) for i in (1, 3, 5)] for h in colors], float)

    # A source triangle's colour is about the mean of its corners' (the map is affine, up
    # to the clipping of corners just outside the box of the centroids).
    Fs = kw["F_source"]
    assert np.abs(rgb(src_v)[Fs].mean(1) - rgb(src_f)).max() <= 1.5  # hex rounding
    # A target vertex inside the matched region is the mean of its triangles' colours.
    Ft = kw["F_target"]
    clean = np.setdiff1d(Ft[~unmatched].ravel(), Ft[unmatched].ravel())
    v = int(clean[0])
    around = np.flatnonzero((Ft == v).any(1))
    assert np.abs(rgb([tgt_v[v]])[0] - rgb([tgt_f[f] for f in around]).mean(0)).max() <= 1.0


def test_animation_page_has_a_speed_box_and_loops_by_default(poses, meshes):
    S, T, names = poses
    Fs, Ft = meshes[1], meshes[3]
    page = web.animation_html(F_source=Fs, F_target=Ft, source_frames=S, target_frames=T,
                                 names=names, fps=24)
    assert re.search(r'id="deftransfer-fps"[^>]*value="24"', page)
    assert '<input id="deftransfer-loop" type="checkbox" checked>' in page
    assert "24 fps, the poses' own rate" in page
    frame = figure(page)["layout"]["updatemenus"][0]["buttons"][0]["args"][1]["frame"]
    assert frame["duration"] == pytest.approx(1000 / 24, abs=1e-3)
    unknown = web.animation_html(F_source=Fs, F_target=Ft, source_frames=S, target_frames=T,
                                    names=names)
    assert re.search(r'id="deftransfer-fps"[^>]*value="1.43"', unknown)
    with pytest.raises(PoseError, match="fps"):
        web.animation_html(F_source=Fs, F_target=Ft, source_frames=S, target_frames=T,
                              names=names, fps=0)


#: A target exported Z-up: the rest-pose rotation from the source's frame is 90 deg about x.
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def test_a_target_in_another_frame_is_drawn_turned_into_the_sources(meshes, corr):
    Vs, Fs, Vt, Ft = meshes
    Vt_z = Vt @ Z_UP.T  # the target as a Z-up export holds it
    kwargs = dict(corr[0], V_target=Vt_z, V_source_deformed=corr[0]["V_source_deformed"] @ Z_UP.T)
    pages = {
        "pose": web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt_z, F_target=Ft,
                                 title="Reference pair", frame=Z_UP),
        "correspondence": web.correspondence_html(**kwargs, frame=Z_UP),
    }
    plain = {
        "pose": web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                                 title="Reference pair"),
        "correspondence": web.correspondence_html(**corr[0]),
    }
    for page, html in pages.items():
        fig, same_frame = figure(html), figure(plain[page])
        # Drawn as the same-frame target is, so seen from the same front, by the same camera...
        np.testing.assert_allclose(data_positions(traces(fig, "target")),
                                   data_positions(traces(same_frame, "target")), atol=1e-6)
        assert fig["layout"]["scene"]["camera"] == same_frame["layout"]["scene"]["camera"]
        # ... while hovering gives the Z-up file's own coordinates.
        truth = {"target": Vt_z}
        if page == "correspondence":
            truth["deformed source"] = kwargs["V_source_deformed"]
        _assert_hover_shows(fig, truth)
    with pytest.raises(MeshError, match="frame: expected a 3 x 3 rotation"):
        web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, title="t",
                         frame=np.diag([1.0, 1, -1]))
