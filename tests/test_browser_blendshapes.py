"""The blendshape page in headless Chromium: a slider per shape mixes the shapes."""

from __future__ import annotations

import numpy as np
import pytest
from browser_util import OpenedPage, missing_reason, pixels, wait_frames
from helpers import bend, icosphere

from deftransfer import web

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(missing_reason() is not None, reason=f"browser tests: {missing_reason()}"),
]

GD = "document.getElementById('deftransfer-plot')"


@pytest.fixture(scope="module")
def page(chromium, tmp_path_factory):
    out = tmp_path_factory.mktemp("shapes")
    V, F = icosphere(3)
    shapes = np.stack([bend(V, 0.8), V * [1.0, 1.5, 1.0], V + [0.0, 0.3, 0.0]])
    web.write_plotly_js(out)
    web.write_page(out / "index.html", web.blendshapes_html(
        V_target=V, F_target=F, shapes=shapes, names=["bend", "tall", "up"],
        links=[("Animation", "animation.html"), ("Reference", "reference.html")],
        summary="3 shapes\n\nsecond paragraph"))
    # (small: SwiftShader's cost of a draw follows its pixels; the tests need the mesh
    # drawn, not large)
    opened = OpenedPage(chromium, out / "index.html", width=800, height=450)
    yield opened, V, shapes
    opened.close()


def plotted(opened) -> np.ndarray:
    """The mesh's vertices as drawn, back in data axes (the plot shows data z, x, y)."""
    xyz = opened.page.evaluate(f"[0, 1, 2].map(a => Array.from({GD}._fullData[0]['xyz'[a]]))")
    P = np.array(xyz).T
    return P[:, [1, 2, 0]]


def slide(opened, k: int, percent: int) -> None:
    opened.page.evaluate(
        """([k, v]) => { const el = document.querySelector(`input[data-k="${k}"]`);
                         el.value = v; el.dispatchEvent(new Event('input')); }""", [k, percent])
    wait_frames(opened.page)


def test_sliders_mix_the_shapes_and_reset(page):
    opened, V, shapes = page
    assert opened.page.locator("input.dt-shape").count() == 3
    np.testing.assert_allclose(plotted(opened), V, atol=1e-6)
    slide(opened, 1, 100)
    np.testing.assert_allclose(plotted(opened), shapes[1], atol=1e-5)
    slide(opened, 2, 50)
    np.testing.assert_allclose(plotted(opened), shapes[1] + 0.5 * (shapes[2] - V), atol=1e-5)
    assert opened.page.inner_text("#dt-w2") == "0.50"
    opened.page.click("#dt-reset")
    wait_frames(opened.page)
    np.testing.assert_allclose(plotted(opened), V, atol=1e-5)
    assert not opened.errors


def test_page_draws_the_mesh_and_lists_the_links(page):
    opened, _, _ = page
    px = pixels(opened.page)
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    assert ((r > b + 45) & (r > 60) & (g > b)).mean() > 0.02  # the orange target is drawn
    assert opened.page.locator("aside a[href='animation.html']").count() == 1
    assert opened.page.locator("#dt-links a").count() == 2
    assert not opened.errors
