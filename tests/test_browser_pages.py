"""Every kind of page in headless Chromium: it loads, its scripts run, nothing is logged as an
error (a syntax error in a static script would stop the page and be reported here).

Each kind once, with the options the other browser tests leave out (a target in another
frame, markers, the fit distance); the blendshape page is test_browser_blendshapes's,
a pose page without markers test_browser's."""

from __future__ import annotations

import numpy as np
import pytest
from browser_util import OpenedPage, missing_reason, wait_frames
from conftest import bend, icosphere

from deftransfer import web

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(missing_reason() is not None, reason=f"browser tests: {missing_reason()}"),
]

#: The rest-pose rotation of a target exported Z-up (pages draw it turned back).
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def pages() -> dict[str, str]:
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vs = Vs * [0.35, 0.8, 1.0] + [0, 1, 0]
    Vt = Vt * [0.45, 0.9, 1.2] + [0, 1.1, 0]
    S = np.stack([Vs, bend(Vs, 0.5), bend(Vs, 1.0)])
    T = np.stack([Vt, bend(Vt, 0.5), bend(Vt, 1.0)]) @ Z_UP.T
    markers = np.array([[0, 0], [40, 120], [100, 300]])
    pairs = np.stack([np.arange(len(Fs)), np.arange(len(Fs))], 1)
    links = [("Reference pair", "reference.html"), ("Animation", "animation.html")]
    return {
        "reference.html": web.pose_html(V_source=Vs, F_source=Fs, V_target=Vt @ Z_UP.T,
                                        F_target=Ft, title="Reference pair", markers=markers,
                                        frame=Z_UP),
        "correspondence.html": web.correspondence_html(
            V_source_deformed=Vt[:len(Vs)] @ Z_UP.T, F_source=Fs, V_target=Vt @ Z_UP.T,
            F_target=Ft, pairs=pairs, markers=markers, similarity="scale 1.2",
            target_distance=np.linspace(0, 0.03, len(Vt)),
            worst_markers=[(1, 40, 120, 0.02)], frame=Z_UP),
        "animation.html": web.animation_html(F_source=Fs, F_target=Ft, source_frames=S,
                                             target_frames=T, names=["a", "b", "c"], fps=12,
                                             frame=Z_UP),
        "index.html": web.index_html(title="Results", links=links, summary="3 poses"),
        "markers.html": web.markers_html(
            V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
            mirror_source=np.arange(len(Vs)), mirror_target=np.arange(len(Vt)),
            source_name="a<b>.obj", save_hint="move it to ./x", warnings=["look <1>-based"]),
        "markers-plain.html": web.markers_html(V_source=Vs, F_source=Fs, V_target=Vt,
                                               F_target=Ft),
    }


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("kinds")
    web.write_plotly_js(out)
    for name, html in pages().items():
        web.write_page(out / name, html)
    return out



# What shows that a page's own script ran, for each kind.
RAN = {
    "animation.html": "() => document.getElementById('deftransfer-fps').value === '12'"
                      " && typeof PAGE === 'object' && PAGE.animation.names.length === 3",
    "markers.html": "() => document.getElementById('deftransfer-plot').dataset.ready === '1'"
                    " && !document.getElementById('mirror').disabled",
    "markers-plain.html": "() => document.getElementById('deftransfer-plot').dataset.ready"
                          " === '1' && document.getElementById('mirror').disabled",
}


@pytest.mark.parametrize("name", sorted(pages()))
def test_every_page_kind_loads_without_errors(chromium, site, name):
    opened = OpenedPage(chromium, site / name, width=1000, height=640)
    page = opened.page
    try:
        if name != "index.html":
            page.wait_for_function("() => typeof PAGE === 'object'"
                                   " && document.getElementById(PAGE.div)._fullLayout")
        if name in RAN:
            page.wait_for_function(RAN[name], timeout=15_000)
        wait_frames(page, 3)
        if name.startswith("markers"):
            # hover and click once: the picker's handlers run too
            page.mouse.move(250, 330)
            page.mouse.move(260, 340)
            page.mouse.down()
            page.mouse.up()
            wait_frames(page, 3)
        if name == "markers.html":
            assert page.inner_text("#warnings") == "⚠ look <1>-based"
            assert page.inner_text("#hint") == "move it to ./x"
            assert "a<b>.obj" in page.inner_text(".dt-titles")
        assert opened.errors == [], opened.errors
    finally:
        opened.close()
