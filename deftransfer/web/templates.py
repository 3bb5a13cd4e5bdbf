"""The HTML around a figure: the package's static files, filled in, with one JSON blob.

Templating
----------
Every page comes from files in ``deftransfer/web/static`` (package data, read with
:mod:`importlib.resources`), in one style: :class:`string.Template` with ``$name``
placeholders. :func:`fill` escapes every value with :func:`html.escape` unless it
is :class:`Markup` (a fragment that :func:`fill` made), so nothing reaches a page
unescaped; a placeholder without a value is an error, not an empty string.

Every page starts with ``head.html`` (its title and inlined style). A plot page is
``page.html`` with its page's body fragment (``plot.html``,
``animation.html``, ``blendshapes.html``, ``picker.html``), its stylesheets and
scripts inlined (so a page is one file beside ``plotly.min.js``), and its data as
ONE JSON blob: ``<script type="application/json" id="deftransfer-data">``, the page's
only such element, read by ``plot.js`` as ``PAGE``. The blob carries the id of the
plot ``<div>``, the figure (``data``, ``layout``, ``frames``), plotly's ``config``
and what the page's own script needs. Inside it ``<`` and ``>`` are written as JSON escapes, so no
``</script>`` can end it early (the text of a ``<script>`` element is not
entity-decoded, so ``&`` needs nothing).

Output is deterministic: the same arrays give byte-identical HTML (a fixed div id,
no time stamps).
"""

from __future__ import annotations

import base64
import string
from functools import cache
from html import escape
from importlib import resources

import numpy as np

__all__ = ["CONFIG", "DATA_ID", "DIV_ID", "PLOTLY_JS", "Markup", "figure_dict", "figure_page",
           "fill", "fill_each", "json_blob", "plot_page", "static_text"]

#: Id of the plot ``<div>`` in every page (fixed, so output is deterministic).
DIV_ID = "deftransfer-plot"
#: Id of the ``<script type="application/json">`` element holding a page's data.
DATA_ID = "deftransfer-data"
#: File name of plotly.js beside the pages; pages load it with a relative ``src``.
PLOTLY_JS = "plotly.min.js"
#: plotly.js options of every plot page.
CONFIG = {"displaylogo": False, "responsive": True, "scrollZoom": True}


class Markup(str):
    """Text that is HTML already (a filled fragment): :func:`fill` inserts it as it is."""


@cache
def static_text(name: str) -> str:
    """The text of ``deftransfer/web/static/<name>``."""
    return resources.files(__package__).joinpath("static", name).read_text(encoding="utf-8")


def fill(name: str, **values: object) -> Markup:
    """The static template ``name`` with its ``$placeholders`` replaced by ``values``.

    Values are escaped with :func:`html.escape` (quotes too, so they are safe in
    attributes) unless they are :class:`Markup`.

    Raises
    ------
    KeyError
        If the template has a placeholder that ``values`` lacks.

    Examples
    --------
    >>> fill("index-link.html", href="a b.html", label="<1>")
    '<li><a href="a b.html">&lt;1&gt;</a></li>\\n'
    """
    safe = {k: v if isinstance(v, Markup) else escape(str(v)) for k, v in values.items()}
    return Markup(string.Template(static_text(name)).substitute(safe))


def fill_each(name: str, rows: list[dict]) -> Markup:
    """:func:`fill` once per row of values, joined."""
    return Markup("".join(fill(name, **row) for row in rows))


def json_blob(payload: dict) -> str:
    """``payload`` as JSON that can sit inside a ``<script>`` element.

    NumPy arrays become plotly's base64 typed arrays (``{"dtype", "bdata"}``).
    plotly's encoder writes ``<``, ``>`` and ``/`` as ``\\u003c`` and so on; ``/``
    is one of the 64 base64 digits, and escaping it makes a page about 16% larger,
    so it is restored inside base64 strings (which hold no ``<``).
    """
    from plotly.io.json import to_json_plotly

    text = to_json_plotly(payload)
    key = '"bdata":"'
    parts = text.split(key)
    for n in range(1, len(parts)):
        end = parts[n].index('"')
        parts[n] = parts[n][:end].replace("\\u002f", "/") + parts[n][end:]
    return key.join(parts)


#: Make every figure through plotly.py's graph objects, validating each property (off:
#: see :func:`figure_dict`; tests/test_web_pages.py turns it on to check each kind of
#: page against it).
VALIDATE = False

#: plotly's empty template (``"none"``) as plotly.py writes it into a figure.
NO_TEMPLATE = {"data": {"scatter": [{"type": "scatter"}]}}

#: plotly.js's short names of the dtypes it reads as typed arrays.
_TYPED = {"int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2", "int32": "i4",
          "uint32": "u4", "float32": "f4", "float64": "f8"}
#: Keys whose arrays plotly.py leaves as lists.
_UNTYPED_KEYS = ("geojson", "layer", "layers", "range")


def figure_dict(data: list[dict], layout: dict, frames: list[dict] | None = None) -> dict:
    """The figure as plotly.py writes it (``Figure(...).to_plotly_json()``), without its
    graph objects: NumPy arrays as plotly.js typed arrays where plotly.py writes them so
    (6 and later), the empty template resolved.

    plotly.py's objects validate every property and are built on first use: a process's
    first page took 120-170 ms, the next ones 3-9 ms each, for figures that are the
    package's own; a test checks each kind of page against them (:data:`VALIDATE`),
    property for property.
    """
    if VALIDATE:
        import plotly.graph_objects as go

        fig = go.Figure(data=data, layout=layout, frames=frames).to_plotly_json()
        if not frames:
            fig.pop("frames", None)
        return fig
    template = layout.get("template")
    if template == "none":
        layout = {**layout, "template": NO_TEMPLATE}
    elif isinstance(template, str):  # (none of the package's figures)
        import plotly.io as pio

        layout = {**layout, "template": pio.templates[template].to_plotly_json()}
    fig = {"data": data, "layout": layout}
    if frames:
        fig["frames"] = frames
    return _typed_arrays(fig) if _plotly_major() >= 6 else fig


def _typed_arrays(value):
    """A copy of ``value`` whose NumPy arrays (values of a dict, not under
    :data:`_UNTYPED_KEYS`) are plotly.js typed arrays, as plotly.py 6 makes them."""
    if isinstance(value, dict):
        return {k: v if k in _UNTYPED_KEYS else
                _typed_array(v) if isinstance(v, np.ndarray) else _typed_arrays(v)
                for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_typed_arrays(v) for v in value]
    return value


def _typed_array(v: np.ndarray):
    """``{"dtype", "bdata"[, "shape"]}`` of ``v`` (64-bit integers narrowed to the
    smallest type holding them); ``v`` itself if empty or of no such type."""
    if v.size == 0:
        return v
    if v.dtype.kind in "iu" and v.dtype.itemsize == 8:
        lo, hi = v.min(), v.max()
        for bits in (8, 16, 32):
            dtype = np.dtype(f"{v.dtype.kind}{bits // 8}")
            if lo >= np.iinfo(dtype).min and hi <= np.iinfo(dtype).max:
                v = v.astype(dtype)
                break
    name = _TYPED.get(str(v.dtype))
    if name is None:
        return v
    typed = {"dtype": name, "bdata": base64.b64encode(np.ascontiguousarray(v)).decode("ascii")}
    if v.ndim > 1:
        typed["shape"] = str(v.shape)[1:-1]
    return typed


@cache
def _plotly_major() -> int:
    from importlib.metadata import version

    return int(version("plotly").split(".")[0])


def plot_page(*, title: str, kind: str, body: Markup, figure: dict, styles: list[str],
              scripts: list[str], data: dict | None = None) -> str:
    """A plot page: ``page.html`` around ``body`` with the blob of ``figure`` and ``data``.

    Parameters
    ----------
    title : str
        The page title (escaped here).
    kind : str
        The page kind (``pose``, ``animation``, ``picker``, ...), the ``<body>`` class
        ``dt-<kind>``.
    body : Markup
        The filled body fragment; it holds the ``<div id="deftransfer-plot">``.
    figure : dict
        ``data``, ``layout`` and optionally ``frames`` (:func:`figure_dict`).
    styles, scripts : list of str
        Static file names, inlined in this order (``plot.js`` comes first on its own).
    data : dict, optional
        What the page's own script reads from the blob besides the figure.
    """
    payload = {"div": DIV_ID, "config": CONFIG, "figure": figure, **(data or {})}
    return fill(
        "page.html",
        head=fill("head.html", title=title,
                  style=Markup("\n".join(static_text(s) for s in styles))),
        kind=kind,
        body=body,
        data_id=DATA_ID,
        data=Markup(json_blob(payload)),
        plotly_js=PLOTLY_JS,
        script=Markup("\n".join(static_text(s) for s in ["plot.js", *scripts])),
    )


def figure_page(kind: str, title: str, data: list[dict], layout: dict) -> str:
    """A page that is its figure alone (plotly's own buttons, no script of its own)."""
    return plot_page(title=title, kind=kind, body=fill("plot.html", div=DIV_ID),
                     figure=figure_dict(data, layout), styles=["page.css"], scripts=[])
