"""Plotly HTML previews of a deformation transfer, from plain arrays.

Every page is a standalone HTML file that loads ``plotly.min.js`` from its own
folder (written once by :func:`write_plotly_js`), so a results folder opens from
``file://`` with no network. The module turns arrays into pages and computes
nothing but what display needs: colours from given positions, a side-by-side
offset, axis ranges.

Page layout
-----------
Meshes are assumed Y-up (as the Sumner & Popovic data are). The source and the
target share one 3D scene, so rotating the view turns both by the same angle
and they keep one scale: the target stays where it is and the source is drawn
shifted along the longer horizontal axis (x or z) to its left, with a gap. The
camera looks along the shorter horizontal axis, which for an animal or a
standing figure is a side or front view, slightly from above.

plotly's turntable rotation always keeps the scene's *z* axis up, so the data
are drawn with plot axes (x, y, z) = data (z, x, y), a rotation that puts data
y upright; the axis titles and hover labels give data names and values, so the
reader never sees the swap (the layout's ``scene.camera.up`` is plot +z, which
is data +y).

Hovering a vertex shows the mesh, the vertex index (plotly's ``pointNumber``)
and the vertex position in data coordinates; for the shifted source the
position shown is the true one, read from ``customdata``. (In the animation,
whose frames carry positions only, the source's label says by how much it is
drawn shifted instead.) Markers are labelled ``k: s→t`` (marker index, source
vertex, target vertex), or only ``k`` when there are more than 30 of them, with
the full label on hover.

Meshes are smooth-shaded (``flatshading=False``): plotly's flat shading relies
on screen-space derivatives and renders with blotchy lighting on software
WebGL (SwiftShader), which is what headless and many remote machines use.

Size
----
Positions are stored as float32 and triangles as uint16 (uint32 for meshes of
more than 65535 vertices), both base64-encoded typed arrays (with plotly's
escaping of ``/`` undone inside them); the vertex index on hover is plotly's
``pointNumber``, so no per-vertex text is stored. For a 22k-vertex target and an
8.4k-vertex source a pose page is about 1.0 MB, the correspondence page 1.9 MB and
a 10-pose animation 5.9 MB (frames carry positions only); with plotly.min.js
(4.8 MB) a whole job's pages stay under 25 MB and take about a second to make.

Output is deterministic: the same arrays give byte-identical HTML (fixed div
id, no time stamps).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import CorrespondenceError, MarkerError, MeshError, OutputError, PoseError
from .io import write_bytes_atomic, write_text_atomic

__all__ = [
    "DIV_ID",
    "PLOTLY_JS",
    "UNMATCHED_COLOR",
    "animation_html",
    "blendshapes_html",
    "correspondence_colors",
    "correspondence_vertex_colors",
    "correspondence_html",
    "index_html",
    "is_plotly_js",
    "page_name",
    "pose_html",
    "write_page",
    "write_plotly_js",
]

#: Marks every page as made by deftransfer (a later run may replace such a page).
_GENERATOR = '<meta name="generator" content="deftransfer">'
#: File name of plotly.js beside the pages; pages load it with a relative ``src``.
PLOTLY_JS = "plotly.min.js"
#: Id of the plot ``<div>`` in every page (fixed, so output is deterministic).
DIV_ID = "deftransfer-plot"
#: Colour of target triangles that no source triangle is paired with.
UNMATCHED_COLOR = "#ff00ff"

SOURCE_COLOR = "#8fa9cc"
TARGET_COLOR = "#e0b383"
_OVERLAY_COLOR = "#3f6fc0"
_SOURCE_MARKER_COLOR = "#17407e"
_TARGET_MARKER_COLOR = "#7a2e00"
# Centroid colours use this part of each RGB channel: bright enough to shade, and
# never as saturated as UNMATCHED_COLOR.
_COLOR_RANGE = (0.22, 0.85)
_LIGHTING = {"ambient": 0.32, "diffuse": 0.68, "specular": 0.15, "roughness": 0.55,
             "fresnel": 0.05}
# The gap between the side-by-side meshes, as a fraction of the longer one.
_GAP = 0.15
_FRAME_MS = 700
# Above this many markers, the points are labelled with their index only (the full
# "k: s→t" label stays in the hover text), or the labels would cover the meshes.
_FULL_MARKER_LABELS = 30


# --------------------------------------------------------------------------------------
# Files


def write_plotly_js(out_dir: str | os.PathLike) -> Path:
    """Write the plotly.js shipped with the installed plotly package into a folder.

    Every page written by this module loads ``plotly.min.js`` from its own folder;
    call this once per output folder. An identical file already there is left
    untouched (no rewrite, same modification time).

    Parameters
    ----------
    out_dir : path-like
        The folder of the pages; created if needed.

    Returns
    -------
    Path
        ``out_dir / "plotly.min.js"``.

    Raises
    ------
    OutputError
        If the folder or file cannot be written.
    """
    from plotly.offline import get_plotlyjs

    path = Path(out_dir) / PLOTLY_JS
    data = get_plotlyjs().encode("utf-8")
    try:
        if path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data:
            return path
    except OSError as err:
        raise OutputError(f"{path}: cannot read ({err.strerror or err})") from err
    write_bytes_atomic(path, data)
    return path


def is_plotly_js(path: str | os.PathLike) -> bool:
    """True if the file at ``path`` is a plotly.js bundle (which may be replaced by the
    installed one)."""
    try:
        with open(path, "rb") as fh:
            return b"plotly.js" in fh.read(512)
    except OSError:
        return False


def write_page(path: str | os.PathLike, html: str) -> None:
    """Write a page (atomically: a failure leaves no half-written file).

    The page needs ``plotly.min.js`` in the same folder: see :func:`write_plotly_js`.

    Raises
    ------
    OutputError
        If the file cannot be written.
    """
    write_text_atomic(path, html)


# --------------------------------------------------------------------------------------
# Checks (cheap; the pipeline validated the meshes already, these catch wiring mistakes)


def _vertices(V: np.ndarray, name: str) -> np.ndarray:
    V = np.asarray(V)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise MeshError(f"{name}: expected an (n, 3) array of positions, got shape {V.shape}")
    V = V.astype(np.float32)
    if not np.isfinite(V).all():
        raise MeshError(f"{name}: positions must be finite (found NaN or inf)")
    return V


def _faces(F: np.ndarray, n: int, name: str) -> np.ndarray:
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.dtype.kind not in "iu":
        raise MeshError(
            f"{name}: expected an (m, 3) integer array of triangles, got {F.dtype} {F.shape}"
        )
    if F.min() < 0 or F.max() >= n:
        raise MeshError(
            f"{name}: vertex index {int(F.max()) if F.max() >= n else int(F.min())} "
            f"is out of range (the mesh has {n} vertices; indices are 0-based)"
        )
    # uint16 halves the page size of meshes up to 65535 vertices.
    return F.astype(np.uint16 if n <= 0xFFFF else np.uint32)


def _index_pairs(A: np.ndarray, bounds: tuple[int, int], name: str, error: type[Exception],
                 what: tuple[str, str]) -> np.ndarray:
    A = np.asarray([] if A is None else A)
    if A.size == 0:
        return np.zeros((0, 2), np.int64)
    if A.ndim != 2 or A.shape[1] != 2 or A.dtype.kind not in "iu":
        raise error(f"{name}: expected a (k, 2) integer array, got {A.dtype} {A.shape}")
    A = A.astype(np.int64)
    for col in (0, 1):
        bad = np.flatnonzero((A[:, col] < 0) | (A[:, col] >= bounds[col]))
        if len(bad):
            r = int(bad[0])
            raise error(
                f"{name}[{r}]: {what[col]} {int(A[r, col])} is out of range "
                f"({what[col]} indices are 0-based, below {bounds[col]})"
            )
    return A


# --------------------------------------------------------------------------------------
# Layout helpers


def _extent(*Vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo = np.min([V.reshape(-1, 3).min(0) for V in Vs], axis=0).astype(np.float64)
    hi = np.max([V.reshape(-1, 3).max(0) for V in Vs], axis=0).astype(np.float64)
    return lo, hi


def _floor_extent(size: np.ndarray) -> np.ndarray:
    """Box extents with none below 2% of the largest (a flat mesh still gets a box)."""
    size = np.asarray(size, dtype=np.float64)
    return np.maximum(size, 0.02 * max(float(size.max()), 1e-12))


# Plotly's turntable rotation (the natural one for meshes) always keeps the scene's
# z axis up: it resets camera.up to +z. So Y-up data are drawn with plot axes
# (X, Y, Z) = data (z, x, y), a cyclic permutation (a rotation: nothing is mirrored)
# that puts data y on plotly's vertical axis. Axis titles and hover labels use the
# data names.
_PLOT_AXES = [2, 0, 1]  # the data axis drawn on plot x, y, z
_DATA_NAMES = "zxy"  # its name
_PLOT_LETTER = "yzx"  # the plot axis that shows data x, y, z


def _plot_coords(V: np.ndarray) -> np.ndarray:
    """Data positions (..., 3) in plot axis order (see ``_PLOT_AXES``)."""
    return np.ascontiguousarray(V[..., _PLOT_AXES])


class _Side:
    """Where the source goes beside the target and where the camera looks from.

    Works in plot coordinates (z up). ``axis`` is the longer horizontal axis: the
    meshes are laid out along it and the camera looks along the other one
    (``view``) from its positive side; ``right`` is the sign of ``axis`` that
    points to screen-right, so the source (shifted by ``shift``) is on the left.
    """

    def __init__(self, source: Sequence[np.ndarray], target: Sequence[np.ndarray]) -> None:
        s_lo, s_hi = _extent(*source)
        t_lo, t_hi = _extent(*target)
        size = np.maximum(s_hi - s_lo, t_hi - t_lo)
        self.axis = 0 if size[0] >= size[1] else 1
        self.view = 1 - self.axis
        # Camera on +view looking at -view with z up: screen-right is -view x z.
        self.right = 1.0 if self.axis == 1 else -1.0
        a = self.axis
        gap = _GAP * max(size[a], 1e-12)
        u_s = np.sort(self.right * np.array([s_lo[a], s_hi[a]]))
        u_t = np.sort(self.right * np.array([t_lo[a], t_hi[a]]))
        self.shift = float(self.right * (u_t[0] - gap - u_s[1]))
        lo = np.minimum(s_lo + np.eye(3)[a] * self.shift, t_lo)
        hi = np.maximum(s_hi + np.eye(3)[a] * self.shift, t_hi)
        self.box = _floor_extent(hi - lo)
        diag = float(np.linalg.norm(hi - lo))
        # Enough decimals for about 5 significant digits at the mesh's scale.
        self.decimals = int(np.clip(4 - np.floor(np.log10(max(diag, 1e-12))), 0, 9))

    @property
    def data_axis(self) -> int:
        """The data axis (0, 1, 2 for x, y, z) the source is shifted along."""
        return _PLOT_AXES[self.axis]

    def shifted(self, P: np.ndarray) -> np.ndarray:
        W = P.copy()
        W[..., self.axis] += np.float32(self.shift)
        return W

    def aspect(self) -> np.ndarray:
        """Box proportions as plotly's ``aspectmode="data"`` computes them."""
        return self.box / np.cbrt(np.prod(self.box))

    def camera(self) -> dict:
        r = self.aspect()
        # Far enough to see the whole box in a landscape window (plotly's 45 degree
        # vertical field of view), from a little above and in front.
        dist = 1.2 * max(r[self.axis] / 1.6, r[2]) + 0.5 * r[self.view]
        eye = np.zeros(3)
        eye[self.view] = 1.0
        eye[2] = 0.22
        eye[self.axis] = -0.18 * self.right
        eye *= dist / np.linalg.norm(eye)
        return {
            "up": {"x": 0, "y": 0, "z": 1},
            "center": {"x": 0, "y": 0, "z": 0},
            "eye": {c: round(float(e), 4) for c, e in zip("xyz", eye, strict=True)},
            "projection": {"type": "perspective"},
        }

    def light(self) -> dict:
        # Far away (so nearly a directional light), on the camera's side and above.
        pos = np.zeros(3)
        pos[self.view] = 1.0
        pos[2] = 1.2
        pos[self.axis] = -0.6 * self.right
        # plotly caps each coordinate at 1e5.
        pos *= 1e5 / np.abs(pos).max()
        return {c: round(float(v), 1) for c, v in zip("xyz", pos, strict=True)}

    def hover(self, label: str, *, true_axis: bool = False, true_all: bool = False,
              note: str = "") -> str:
        """A vertex hover template; ``true_axis`` reads the shifted coordinate from customdata,
        ``true_all`` every coordinate (``customdata[0..2]``, of a mesh drawn turned)."""
        return (f"<b>{label}</b> v %{{pointNumber}}<br>" + self.coords(true_axis, true_all)
                + note + "<extra></extra>")

    def coords(self, true_axis: bool = False, true_all: bool = False) -> str:
        """``x …<br>y …<br>z …`` in data coordinates, read from the plot's axes."""
        f = f":.{self.decimals}f"
        parts = []
        for d, name in enumerate("xyz"):
            letter = _PLOT_LETTER[d]
            if true_all:
                src = f"customdata[{d}]"
            else:
                src = "customdata" if (true_axis and d == self.data_axis) else letter
            parts.append(f"{name} %{{{src}{f}}}")
        return "<br>".join(parts)


def _frame(frame: np.ndarray | None) -> np.ndarray | None:
    """The rotation target-frame meshes are drawn turned back by (None: the identity)."""
    if frame is None:
        return None
    R = np.asarray(frame, np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all() or not np.allclose(
            R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise MeshError(f"frame: expected a 3 x 3 rotation matrix, got shape {R.shape}")
    return None if np.array_equal(R, np.eye(3)) else R


def _turned(V: np.ndarray, frame: np.ndarray | None) -> np.ndarray:
    """Target-frame positions ``(..., 3)`` in the source's frame: ``R^T x`` for each."""
    return V if frame is None else (V @ frame).astype(V.dtype)


def _axis(title: str, rng: Sequence[float] | None = None) -> dict:
    ax = {
        "title": {"text": title},
        "showbackground": True,
        "backgroundcolor": "#f3f4f6",
        "gridcolor": "#dcdfe4",
        "zerolinecolor": "#c5c9d0",
        "showspikes": False,
    }
    if rng is not None:
        ax["range"] = [float(rng[0]), float(rng[1])]
        ax["autorange"] = False
    return ax


def _scene(side: _Side, ranges: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The 3D scene: axes titled with data names, equal aspect, the side camera.

    With ``ranges`` (plot coordinates) the axes are fixed to them, with the
    proportions ``aspectmode="data"`` would give, so nothing moves between frames.
    """
    if ranges is not None:
        side.box = _floor_extent(ranges[1] - ranges[0])
    scene = {"camera": side.camera(), "dragmode": "turntable"}
    if ranges is None:
        scene["aspectmode"] = "data"
        for a, c in enumerate("xyz"):
            scene[c + "axis"] = _axis(_DATA_NAMES[a])
    else:
        scene["aspectmode"] = "manual"
        scene["aspectratio"] = {c: float(r) for c, r in zip("xyz", side.aspect(), strict=True)}
        for a, c in enumerate("xyz"):
            scene[c + "axis"] = _axis(_DATA_NAMES[a], (ranges[0][a], ranges[1][a]))
    return scene


def _layout(title: str, subtitle: str, scene: dict, *, bottom: int = 0) -> dict:
    return {
        "template": "none",
        "title": {"text": f"{_escape(title)}<br><sup>{subtitle}</sup>" if subtitle
                  else _escape(title), "x": 0.02, "xanchor": "left"},
        "font": {"family": "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif",
                 "size": 13, "color": "#222"},
        "paper_bgcolor": "#ffffff",
        "margin": {"l": 0, "r": 0, "t": 60, "b": bottom},
        "legend": {"x": 0.99, "xanchor": "right", "y": 0.99, "bgcolor": "rgba(255,255,255,0.8)"},
        "hoverlabel": {"bgcolor": "#ffffff", "font": {"size": 12}},
        "scene": scene,
    }


def _mesh(V: np.ndarray, F: np.ndarray, *, name: str, hovertemplate: str, light: dict,
          color: str | None = None, facecolor: list[str] | None = None,
          vertexcolor: list[str] | None = None, intensity: dict | None = None,
          customdata: np.ndarray | None = None, opacity: float = 1.0,
          visible: bool = True) -> dict:
    trace = {
        "type": "mesh3d",
        "name": name,
        "x": np.ascontiguousarray(V[:, 0]),
        "y": np.ascontiguousarray(V[:, 1]),
        "z": np.ascontiguousarray(V[:, 2]),
        "i": np.ascontiguousarray(F[:, 0]),
        "j": np.ascontiguousarray(F[:, 1]),
        "k": np.ascontiguousarray(F[:, 2]),
        "flatshading": False,
        "lighting": _LIGHTING,
        "lightposition": light,
        "hovertemplate": hovertemplate,
        "showlegend": True,
        "showscale": False,
    }
    # With per-face or per-vertex colours, color only paints the legend swatch.
    per_element = facecolor is not None or vertexcolor is not None or intensity is not None
    trace["color"] = "#9a9a9a" if per_element else color
    if facecolor is not None:
        trace["facecolor"] = facecolor
    if vertexcolor is not None:
        trace["vertexcolor"] = vertexcolor
    if intensity is not None:  # {"intensity": values, "colorscale": ..., "colorbar": ...}
        trace.update(intensity, showscale=True)
    if customdata is not None:
        trace["customdata"] = customdata
    if opacity < 1.0:
        trace["opacity"] = opacity
    if not visible:
        trace["visible"] = False
    return trace


def _markers(P: np.ndarray, labels: list[str], *, name: str, color: str, side: _Side,
             true_axis: np.ndarray | None = None, true_all: np.ndarray | None = None,
             visible: bool = True) -> dict:
    shown = labels if len(labels) <= _FULL_MARKER_LABELS else [str(k) for k in range(len(labels))]
    trace = {
        "type": "scatter3d",
        "name": name,
        "mode": "markers+text",
        "x": np.ascontiguousarray(P[:, 0]),
        "y": np.ascontiguousarray(P[:, 1]),
        "z": np.ascontiguousarray(P[:, 2]),
        "text": shown,
        "hovertext": labels,
        "textposition": "top center",
        "textfont": {"size": 11, "color": color},
        "marker": {"size": 4, "color": color, "opacity": 1.0},
        "hovertemplate": "<b>marker %{hovertext}</b> (source v → target v)<br>"
        + side.coords(true_axis is not None, true_all is not None) + "<extra></extra>",
        "showlegend": True,
    }
    if true_axis is not None or true_all is not None:
        trace["customdata"] = np.ascontiguousarray(true_axis if true_all is None else true_all)
    if not visible:
        trace["visible"] = False
    return trace


# plotly rejects the promise of an animation that a newer one interrupts (Pause, or a
# slider click while playing) with no reason, and its buttons do not catch it, so
# every such click would log "Uncaught (in promise) undefined". Those, and only
# those, are not errors.
_QUIET_INTERRUPTS = (
    "<script>window.addEventListener('unhandledrejection',"
    "function(e){if(e.reason===undefined){e.preventDefault();}});</script>"
)


def _html(title: str, data: list[dict], layout: dict, *,
          frames: list[dict] | None = None, panel: str = "", extra: str = "") -> str:
    """A full page around the figure; plotly.js comes from ``plotly.min.js`` beside it.

    ``panel`` is HTML shown in a column right of the figure (with its scripts);
    ``extra`` is HTML added at the end of the page (controls with their scripts).
    """
    import plotly.graph_objects as go
    import plotly.io as pio

    fig = go.Figure(data=data, layout=layout, frames=frames)
    div = pio.to_html(
        fig,
        include_plotlyjs=PLOTLY_JS,
        full_html=False,
        div_id=DIV_ID,
        auto_play=False,
        config={"displaylogo": False, "responsive": True, "scrollZoom": True},
        default_width="100%",
        default_height="100%",
    )
    div = _unescape_base64(div)
    missing = (
        '<p style="margin:1em;color:#b00020">This page needs <code>plotly.min.js</code> in '
        "its folder; it is written there with the page. Copy it back beside this file.</p>"
    )
    head = [
        '<meta charset="utf-8">',
        _GENERATOR,
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_escape(title)}</title>",
        "<style>html,body{margin:0;height:100%;overflow:hidden;background:#fff}</style>",
    ]
    if frames:
        head.append(_QUIET_INTERRUPTS)
    fallback = (f"<script>if(!window.Plotly){{document.body.insertAdjacentHTML('afterbegin',"
                f"{json.dumps(missing)});}}</script>")
    if panel:
        # The panel comes first, so the figure's width is known when plotly sizes it.
        head.append("<style>.dt-page{display:flex;flex-direction:row-reverse;height:100%}"
                    ".dt-plot{flex:1;min-width:0}"
                    ".dt-panel{width:min(30rem,42%);overflow:auto;padding:.75rem 1rem;"
                    "box-sizing:border-box;border-left:1px solid #e4e6ea;font:13px system-ui,"
                    "-apple-system,'Segoe UI',Roboto,sans-serif;color:#222}</style>")
        div = (f'<div class="dt-page"><aside class="dt-panel">{panel}</aside>'
               f'<div class="dt-plot">{div}</div></div>')
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n" + "\n".join(head)
            + f"\n</head>\n<body>\n{div}\n{fallback}\n{extra}</body>\n</html>\n")


def _unescape_base64(div: str) -> str:
    """Undo plotly's ``/`` -> ``\\u002f`` escaping inside base64 arrays.

    plotly escapes ``<``, ``>`` and ``/`` in its JSON so that no ``</script>`` can
    appear; ``/`` is one of the 64 base64 digits, and escaping it makes a page
    about 16% larger. Base64 contains no ``<``, so restoring ``/`` there is safe.
    """
    key = '"bdata":"'
    parts = div.split(key)
    for n in range(1, len(parts)):
        end = parts[n].index('"')
        parts[n] = parts[n][:end].replace("\\u002f", "/") + parts[n][end:]
    return key.join(parts)


def _escape(text: str) -> str:
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;").replace("'", "&#x27;"))


def _hex(rgb: np.ndarray) -> list[str]:
    """``#rrggbb`` strings from an (m, 3) array of RGB in [0, 1]."""
    c = np.clip(np.round(np.asarray(rgb) * 255.0), 0, 255).astype(np.uint32)
    packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return np.char.mod("#%06x", packed).tolist()


def _count(n: int, what: str) -> str:
    return f"{n:,} {what}" + ("" if n == 1 else "s")


# --------------------------------------------------------------------------------------
# Pages


def correspondence_colors(
    *, V_source_deformed: np.ndarray, F_source: np.ndarray, F_target: np.ndarray,
    pairs: np.ndarray, unmatched_color: str = UNMATCHED_COLOR,
) -> tuple[list[str], list[str], np.ndarray]:
    """Triangle colours that show which regions correspond.

    Each source triangle takes the colour of its centroid's position in the
    deformed source's bounding box (x, y, z mapped to red, green, blue, within
    ``_COLOR_RANGE``); each target triangle takes the mean colour of the source
    triangles paired with it, or ``unmatched_color`` when it has no pair.

    Parameters
    ----------
    V_source_deformed : (n_s, 3) float array
        Source vertices after the last correspondence iteration.
    F_source : (m_s, 3) int array
        Source triangles.
    F_target : (m_t, 3) int array
        Target triangles (only their count is used).
    pairs : (k, 2) int array
        ``(source triangle, target triangle)`` pairs.
    unmatched_color : str
        Colour of target triangles without a pair.
    similarity : str
        The rest-pose similarity in words (``Similarity.summary()``), for the subtitle.

    Returns
    -------
    source_colors : list of m_s str
        ``#rrggbb`` per source triangle.
    target_colors : list of m_t str
        ``#rrggbb`` per target triangle.
    unmatched : (m_t,) bool array
        True for target triangles without a pair.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> F = np.array([[0, 1, 2], [0, 1, 3]])
    >>> src, tgt, unmatched = correspondence_colors(
    ...     V_source_deformed=V, F_source=F, F_target=F, pairs=np.array([[1, 1]]))
    >>> tgt[1] == src[1], tgt[0], unmatched.tolist()
    (True, '#ff00ff', [True, False])
    """
    V = np.asarray(V_source_deformed, dtype=np.float64)
    F_source = np.asarray(F_source)
    m_t = len(F_target)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    centroids = V[F_source].mean(axis=1)
    lo, hi = centroids.min(0), centroids.max(0)
    t = (centroids - lo) / np.where(hi > lo, hi - lo, 1.0)
    rgb_s = _COLOR_RANGE[0] + (_COLOR_RANGE[1] - _COLOR_RANGE[0]) * t
    counts = np.bincount(pairs[:, 1], minlength=m_t).astype(np.float64)
    sums = np.stack(
        [np.bincount(pairs[:, 1], weights=rgb_s[pairs[:, 0], c], minlength=m_t) for c in range(3)],
        axis=1,
    )
    unmatched = counts == 0
    rgb_t = sums / np.maximum(counts, 1.0)[:, None]
    target = _hex(rgb_t)
    for f in np.flatnonzero(unmatched):
        target[f] = unmatched_color
    return _hex(rgb_s), target, unmatched


def correspondence_vertex_colors(
    *, V_source_deformed: np.ndarray, F_source: np.ndarray, n_target: int,
    F_target: np.ndarray, pairs: np.ndarray, unmatched_color: str = UNMATCHED_COLOR,
) -> tuple[list[str], list[str]]:
    """The colours of :func:`correspondence_colors`, per vertex.

    plotly's hover reports the picked *triangle* of a mesh coloured per face, but
    the vertex under the cursor (the nearest corner of the front-most triangle)
    of a mesh coloured per vertex, so the correspondence page colours vertices:
    a source vertex by its position in the box of the deformed source's
    centroids (as its triangles are coloured), a target vertex by the mean colour
    of its matched triangles, or ``unmatched_color`` when any of its triangles has
    no pair (so every unmatched triangle is drawn entirely in it).

    Returns
    -------
    source_colors : list of n_s str
    target_colors : list of n_target str

    Examples
    --------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> F = np.array([[0, 1, 2], [0, 1, 3]])
    >>> src, tgt = correspondence_vertex_colors(
    ...     V_source_deformed=V, F_source=F, n_target=4, F_target=F, pairs=np.array([[1, 1]]))
    >>> tgt[3] != '#ff00ff', tgt[0] == tgt[2] == '#ff00ff'
    (True, True)
    """
    V = np.asarray(V_source_deformed, dtype=np.float64)
    F_source = np.asarray(F_source)
    F_target = np.asarray(F_target, np.int64)
    m_t = len(F_target)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    centroids = V[F_source].mean(axis=1)
    lo, hi = centroids.min(0), centroids.max(0)
    t = np.clip((V - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)
    rgb_v = _COLOR_RANGE[0] + (_COLOR_RANGE[1] - _COLOR_RANGE[0]) * t
    tc = (V[F_source] - lo) / np.where(hi > lo, hi - lo, 1.0)
    rgb_f = _COLOR_RANGE[0] + (_COLOR_RANGE[1] - _COLOR_RANGE[0]) * tc.mean(axis=1)
    counts = np.bincount(pairs[:, 1], minlength=m_t).astype(np.float64)
    face = np.stack([np.bincount(pairs[:, 1], weights=rgb_f[pairs[:, 0], c], minlength=m_t)
                     for c in range(3)], axis=1) / np.maximum(counts, 1.0)[:, None]
    matched = counts > 0
    corners = F_target[matched].ravel()
    weight = np.bincount(corners, minlength=n_target).astype(np.float64)
    sums = np.stack([np.bincount(corners, weights=np.repeat(face[matched, c], 3),
                                 minlength=n_target) for c in range(3)], axis=1)
    rgb_t = sums / np.maximum(weight, 1.0)[:, None]
    target = _hex(rgb_t)
    bad = np.zeros(n_target, bool)
    bad[F_target[~matched].ravel()] = True
    bad |= weight == 0
    for v in np.flatnonzero(bad):
        target[v] = unmatched_color
    return _hex(rgb_v), target


def correspondence_html(
    *,
    V_source_deformed: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    pairs: np.ndarray,
    markers: np.ndarray,
    title: str = "Correspondence",
    unmatched_color: str = UNMATCHED_COLOR,
    similarity: str = "",
    target_distance: np.ndarray | None = None,
    worst_markers: Sequence[tuple[int, int, int, float]] | None = None,
    frame: np.ndarray | None = None,
) -> str:
    """A page showing the triangle correspondence between source and target.

    The target and the source as deformed by the last correspondence iteration
    (already in the target's shape) are shown side by side; a button switches to
    an overlay, with the deformed source drawn as a translucent shell over the
    target. Triangles are coloured by :func:`correspondence_colors`, so
    corresponding regions share a colour; target triangles with no pair are drawn
    in ``unmatched_color`` and counted in a note. Markers are labelled points
    ``"k: s→t"`` on both meshes.

    Parameters
    ----------
    V_source_deformed : (n_s, 3) float array
        Source vertices after the last correspondence iteration.
    F_source : (m_s, 3) int array
        Source triangles.
    V_target : (n_t, 3) float array
        Target vertices.
    F_target : (m_t, 3) int array
        Target triangles.
    pairs : (k, 2) int array
        ``(source triangle, target triangle)`` pairs.
    markers : (j, 2) int array
        ``(source vertex, target vertex)`` marker pairs (may be empty).
    title : str
        Page and plot title.
    unmatched_color : str
        Colour of target triangles without a pair.
    similarity : str
        The rest-pose similarity in words (``Similarity.summary()``), for the subtitle.
    target_distance : (n_t,) float array, optional
        Each target vertex's distance to the deformed source, as a fraction of the
        target's size (:func:`deftransfer.diagnostics.fit_findings`): a "Fit
        distance" button shows the target as a heat map of it, with a colour bar.
    worst_markers : sequence of (k, source vertex, target vertex, residual), optional
        The markers that fit the rest-pose similarity worst (residual as a fraction
        of the target's size), listed in the page's note.
    frame : (3, 3) float array, optional
        The rotation of the rest-pose similarity (source -> target frame). Both
        meshes (in the target's frame) are drawn turned back by it, so the page looks at the
        target from the source's front (a Z-up target is not seen from below);
        hovering shows their true coordinates.

    Returns
    -------
    str
        The HTML page; write it beside ``plotly.min.js`` (:func:`write_plotly_js`).

    Raises
    ------
    MeshError, CorrespondenceError, MarkerError
        If an array has the wrong shape or an index is out of range.

    Notes
    -----
    The meshes are coloured per vertex (:func:`correspondence_vertex_colors`), so
    hovering shows the vertex under the cursor, not a triangle number.
    """
    Vs = _vertices(V_source_deformed, "V_source_deformed")
    Fs = _faces(F_source, len(Vs), "F_source")
    Vt = _vertices(V_target, "V_target")
    Ft = _faces(F_target, len(Vt), "F_target")
    pairs = _index_pairs(pairs, (len(Fs), len(Ft)), "pairs", CorrespondenceError,
                         ("source triangle", "target triangle"))
    markers = _index_pairs(markers, (len(Vs), len(Vt)), "markers", MarkerError,
                           ("source vertex", "target vertex"))
    _, _, unmatched = correspondence_colors(
        V_source_deformed=Vs, F_source=Fs, F_target=Ft, pairs=pairs,
        unmatched_color=unmatched_color,
    )
    src_colors, tgt_colors = correspondence_vertex_colors(
        V_source_deformed=Vs, F_source=Fs, n_target=len(Vt), F_target=Ft, pairs=pairs,
        unmatched_color=unmatched_color,
    )
    R = _frame(frame)
    turned = R is not None
    Ps, Pt = _plot_coords(_turned(Vs, R)), _plot_coords(_turned(Vt, R))
    side = _Side([Ps], [Pt])
    light = side.light()
    labels = [f"{k}: {s}→{t}" for k, (s, t) in enumerate(markers.tolist())]
    Ms, Mt = Ps[markers[:, 0]], Pt[markers[:, 1]]
    # Hover shows true positions: of the shifted axis, or all three when drawn turned.
    true_s, true_ms = (Vs, Vs[markers[:, 0]]) if turned else (Ps[:, side.axis],
                                                              Ms[:, side.axis])
    data = [
        _mesh(Pt, Ft, name="target", vertexcolor=tgt_colors, light=light,
              customdata=Vt if turned else None,
              hovertemplate=side.hover("target", true_all=turned)),
        _markers(Mt, labels, name="target markers", color=_TARGET_MARKER_COLOR, side=side,
                 true_all=Vt[markers[:, 1]] if turned else None),
        _mesh(side.shifted(Ps), Fs, name="deformed source", vertexcolor=src_colors, light=light,
              customdata=true_s,
              hovertemplate=side.hover("deformed source", true_axis=True, true_all=turned)),
        _markers(side.shifted(Ms), labels, name="source markers", color=_SOURCE_MARKER_COLOR,
                 side=side, true_axis=None if turned else true_ms,
                 true_all=true_ms if turned else None),
        _mesh(Ps, Fs, name="deformed source (overlay)", color=_OVERLAY_COLOR, opacity=0.35,
              light=light, customdata=Vs if turned else None,
              hovertemplate=side.hover("deformed source", true_all=turned), visible=False),
        _markers(Ms, labels, name="source markers (overlay)", color=_SOURCE_MARKER_COLOR,
                 side=side, true_all=true_ms if turned else None, visible=False),
    ]
    views = [
        {"label": "Side by side", "method": "restyle",
         "args": [{"visible": [True, True, True, True, False, False]}]},
        {"label": "Overlay", "method": "restyle",
         "args": [{"visible": [True, True, False, False, True, True]}]},
    ]
    if target_distance is not None:
        d = np.asarray(target_distance, np.float64).reshape(-1)
        if d.shape != (len(Vt),) or not np.isfinite(d).all():
            raise MeshError(f"target_distance: expected {len(Vt)} finite distances, got {d.shape}")
        percent = (100.0 * d).astype(np.float32)
        top = float(max(np.percentile(percent, 99), 1.5))
        data.append(_mesh(Pt, Ft, name="target (fit distance)", light=light, visible=False,
                          customdata=np.column_stack([Vt, percent]) if turned else percent,
                          hovertemplate=side.hover(
                              "target", true_all=turned, note="<br>fit distance %{customdata"
                              + ("[3]" if turned else "") + ":.2f} %"),
                          intensity={
                              "intensity": percent, "cmin": 0.0, "cmax": round(top, 2),
                              "colorscale": "YlOrRd",
                              "colorbar": {"title": {"text": "distance to the<br>deformed "
                                                     "source<br>(% of target size)"},
                                           "len": 0.6, "thickness": 14, "x": 0.99,
                                           "xanchor": "right"},
                          }))
        for view in views:
            view["args"][0]["visible"].append(False)
        views.append({"label": "Fit distance", "method": "restyle",
                      "args": [{"visible": [False, True, True, True, False, False, True]}]})
    n_un = int(unmatched.sum())
    subtitle = (
        f"source {len(Vs):,} vertices, "
        f"{_count(len(Fs), 'triangle')}; target {len(Vt):,} vertices, "
        f"{_count(len(Ft), 'triangle')}; {_count(len(pairs), 'triangle pair')}, "
        f"{_count(len(markers), 'marker')}"
        + (f"; target = source × {_escape(similarity)}" if similarity else "")
    )
    # Buttons and the note sit in the bottom margin, below the scene.
    layout = _layout(title, subtitle, _scene(side), bottom=80 if worst_markers else 64)
    layout["updatemenus"] = [{
        "type": "buttons",
        "direction": "right",
        "active": 0,
        "x": 0.01, "xanchor": "left", "y": 0.0, "yanchor": "top",
        "pad": {"t": 14},
        "bgcolor": "#ffffff",
        "buttons": views,
    }]
    worst = ""
    if worst_markers:
        worst = ("<br>worst rest-pose fit (% of target size): "
                 + ", ".join(f"{k}: {s}→{t} {100 * r:.1f} %" for k, s, t, r in worst_markers))
    layout["annotations"] = [{
        "xref": "paper", "yref": "paper", "x": 0.99, "y": 0.0,
        "xanchor": "right", "yanchor": "top", "align": "right", "showarrow": False,
        "bgcolor": "rgba(255,255,255,0.85)",
        "text": (
            f"<span style='color:{unmatched_color}'>■</span> target triangles with no pair: "
            f"{n_un:,} of {len(Ft):,} ({100.0 * n_un / len(Ft):.1f}%)<br>"
            "colour = position on the deformed source; a target triangle takes the mean "
            "colour of its source partners<br>"
            + ("markers: k: source vertex → target vertex" if len(markers) <= _FULL_MARKER_LABELS
               else "markers: k (hover one for k: source vertex → target vertex)")
            + worst
        ),
    }]
    return _html(title, data, layout)


def pose_html(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    title: str,
    markers: np.ndarray | None = None,
    frame: np.ndarray | None = None,
) -> str:
    """A page showing one source pose and its transfer to the target, side by side.

    Both meshes are in one scene (the source shifted beside the target), so they
    are always seen from the same angle and at the same scale. Hovering a vertex
    shows its index and position, which is how markers are picked; on the
    reference pair, pass ``markers`` to show the current ones.

    Parameters
    ----------
    V_source : (n_s, 3) float array
        Source vertices in this pose.
    F_source : (m_s, 3) int array
        Source triangles.
    V_target : (n_t, 3) float array
        Target vertices in this pose (the transfer result).
    F_target : (m_t, 3) int array
        Target triangles.
    title : str
        Page and plot title (e.g. the pose name).
    markers : (j, 2) int array, optional
        ``(source vertex, target vertex)`` marker pairs to show as labelled points
        ``"k: s→t"`` on both meshes (only meaningful in the reference pose).
    frame : (3, 3) float array, optional
        The rotation of the rest-pose similarity (source -> target frame). The
        target-frame meshes are drawn turned back by it, so the page looks at the
        target from the source's front (a Z-up target is not seen from below);
        hovering shows their true coordinates.

    Returns
    -------
    str
        The HTML page; write it beside ``plotly.min.js`` (:func:`write_plotly_js`).

    Raises
    ------
    MeshError, MarkerError
        If an array has the wrong shape or an index is out of range.
    """
    Vs = _vertices(V_source, "V_source")
    Fs = _faces(F_source, len(Vs), "F_source")
    Vt = _vertices(V_target, "V_target")
    Ft = _faces(F_target, len(Vt), "F_target")
    R = _frame(frame)
    Ps, Pt = _plot_coords(Vs), _plot_coords(_turned(Vt, R))
    side = _Side([Ps], [Pt])
    light = side.light()
    data = [
        _mesh(side.shifted(Ps), Fs, name="source", color=SOURCE_COLOR, light=light,
              customdata=Ps[:, side.axis], hovertemplate=side.hover("source", true_axis=True)),
        _mesh(Pt, Ft, name="target", color=TARGET_COLOR, light=light,
              customdata=None if R is None else Vt,
              hovertemplate=side.hover("target", true_all=R is not None)),
    ]
    subtitle = (f"source (left) {len(Vs):,} vertices, {_count(len(Fs), 'triangle')}; "
                f"target (right) {len(Vt):,} vertices, {_count(len(Ft), 'triangle')}")
    if markers is not None:
        markers = _index_pairs(markers, (len(Vs), len(Vt)), "markers", MarkerError,
                               ("source vertex", "target vertex"))
        labels = [f"{k}: {s}→{t}" for k, (s, t) in enumerate(markers.tolist())]
        Ms = Ps[markers[:, 0]]
        data += [
            _markers(side.shifted(Ms), labels, name="source markers",
                     color=_SOURCE_MARKER_COLOR, side=side, true_axis=Ms[:, side.axis]),
            _markers(Pt[markers[:, 1]], labels, name="target markers",
                     color=_TARGET_MARKER_COLOR, side=side,
                     true_all=None if R is None else Vt[markers[:, 1]]),
        ]
        subtitle += f"; {_count(len(markers), 'marker')}"
    return _html(title, data, _layout(title, subtitle, _scene(side)))


def animation_html(
    *,
    F_source: np.ndarray,
    F_target: np.ndarray,
    source_frames: np.ndarray,
    target_frames: np.ndarray,
    names: Sequence[str],
    title: str = "Animation",
    frame_ms: int = _FRAME_MS,
    fps: float | None = None,
    frame: np.ndarray | None = None,
) -> str:
    """A page that plays all poses: source and transferred target side by side.

    Play/pause buttons and a slider labelled with the pose names; the axis ranges
    cover every frame, so nothing jumps. Faces and colours are stored once; each
    frame carries only the vertex positions of the two meshes.

    Parameters
    ----------
    F_source : (m_s, 3) int array
        Source triangles.
    F_target : (m_t, 3) int array
        Target triangles.
    source_frames : (P, n_s, 3) float array
        Source vertices of every pose.
    target_frames : (P, n_t, 3) float array
        Target vertices of every pose (the transfer results).
    names : sequence of P str
        Pose names, shown on the slider (repeated names get a ``#k`` suffix, as
        plotly frames need unique names).
    title : str
        Page and plot title.
    frame_ms : int
        Time each pose is shown when playing, in milliseconds, when ``fps`` is not given.
    fps : float, optional
        The poses' own frame rate (an animation's), when known: the page plays at it.
    frame : (3, 3) float array, optional
        The rotation of the rest-pose similarity (source -> target frame): the
        target is drawn turned back by it, so it is seen from the source's front
        (its hover then gives positions in the source's frame, and says so).

    Notes
    -----
    Below the plot, a frame-rate box sets the playing speed (it starts at ``fps``,
    or at ``1000 / frame_ms``) and a "loop" box (on) starts again from the first
    pose at the end.

    Returns
    -------
    str
        The HTML page; write it beside ``plotly.min.js`` (:func:`write_plotly_js`).

    Raises
    ------
    PoseError
        If the frame stacks or names do not agree in count or vertex count.
    MeshError
        If a face array is malformed.
    """
    S = np.asarray(source_frames)
    T = np.asarray(target_frames)
    names = [str(n) for n in names]
    if fps is not None:
        if not 0 < fps <= _MAX_FPS:
            raise PoseError(f"fps: expected a frame rate above 0 and up to {_MAX_FPS}, got {fps}")
        frame_ms = 1000.0 / fps
    if S.ndim != 3 or S.shape[2] != 3 or T.ndim != 3 or T.shape[2] != 3:
        raise PoseError(
            "source_frames and target_frames: expected (P, n, 3) arrays, got shapes "
            f"{S.shape} and {T.shape}"
        )
    if not (len(S) == len(T) == len(names)) or len(S) == 0:
        raise PoseError(
            f"animation: {len(S)} source frames, {len(T)} target frames and {len(names)} "
            "names; expected the same number (at least 1) of each"
        )
    S = _vertices(S.reshape(-1, 3), "source_frames").reshape(S.shape)
    T = _vertices(T.reshape(-1, 3), "target_frames").reshape(T.shape)
    Fs = _faces(F_source, S.shape[1], "F_source")
    Ft = _faces(F_target, T.shape[1], "F_target")
    names = _unique(names)
    R = _frame(frame)
    S, T = _plot_coords(S), _plot_coords(_turned(T, R))
    side = _Side([S], [T])
    S = side.shifted(S)
    lo, hi = _extent(S, T)
    # Pad every axis by a little of the largest extent (also gives a flat axis a range).
    pad = 0.03 * max(float(np.max(hi - lo)), 1e-12)
    light = side.light()
    shift = f"{side.shift:+.{side.decimals}f}"
    note = f"<br><i>drawn shifted by {shift} in {'xyz'[side.data_axis]}</i>"
    data = [
        _mesh(S[0], Fs, name="source", color=SOURCE_COLOR, light=light,
              hovertemplate=side.hover("source", note=note)),
        _mesh(T[0], Ft, name="target", color=TARGET_COLOR, light=light,
              hovertemplate=side.hover("target", note="" if R is None else
                                       "<br><i>drawn turned into the source's frame</i>")),
    ]
    frames = [
        {
            "name": name,
            "traces": [0, 1],
            "data": [
                {"type": "mesh3d", "x": np.ascontiguousarray(Sp[:, 0]),
                 "y": np.ascontiguousarray(Sp[:, 1]), "z": np.ascontiguousarray(Sp[:, 2])},
                {"type": "mesh3d", "x": np.ascontiguousarray(Tp[:, 0]),
                 "y": np.ascontiguousarray(Tp[:, 1]), "z": np.ascontiguousarray(Tp[:, 2])},
            ],
        }
        for name, Sp, Tp in zip(names, S, T, strict=True)
    ]
    subtitle = (f"{_count(len(names), 'pose')}; source (left) {S.shape[1]:,} vertices, "
                f"target (right) {T.shape[1]:,} vertices"
                + (f"; {fps:g} fps, the poses' own rate" if fps is not None else ""))
    # Play/pause and the slider sit in the bottom margin, below the scene.
    layout = _layout(title, subtitle, _scene(side, (lo - pad, hi + pad)), bottom=84)
    still = {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
             "transition": {"duration": 0}}
    layout["updatemenus"] = [{
        "type": "buttons",
        "direction": "left",
        "showactive": False,
        "x": 0.01, "xanchor": "left", "y": 0.0, "yanchor": "top",
        "pad": {"r": 10, "t": 38},
        "bgcolor": "#ffffff",
        "buttons": [
            {"label": "▶ Play", "method": "animate",
             "args": [None, {"frame": {"duration": round(float(frame_ms), 3), "redraw": True},
                             "transition": {"duration": 0}, "fromcurrent": True,
                             "mode": "immediate"}]},
            {"label": "❚❚ Pause", "method": "animate",
             "args": [[None], {"mode": "immediate", "frame": {"duration": 0, "redraw": False},
                               "transition": {"duration": 0}}]},
        ],
    }]
    layout["sliders"] = [{
        "active": 0,
        "x": 0.2, "xanchor": "left", "len": 0.78, "y": 0.0, "yanchor": "top",
        "pad": {"t": 6, "b": 0},
        "currentvalue": {"prefix": "pose: ", "visible": True, "xanchor": "left"},
        "transition": {"duration": 0},
        "steps": [{"label": _escape(name), "method": "animate", "args": [[name], still]}
                  for name in names],
    }]
    controls = _ANIMATION_CONTROLS.format(
        fps=f"{1000.0 / frame_ms:.3g}", names=json.dumps(names).replace("<", "\\u003c"))
    return _html(title, data, layout, frames=frames, extra=controls)


#: The frame-rate box accepts up to this many poses per second.
_MAX_FPS = 120

# The speed box and the loop switch of the animation page. plotly's own Play button
# plays once at the duration in its arguments: a new rate is written there; at the
# end of a play (not after a pause or a slider step) the loop starts again.
_ANIMATION_CONTROLS = """<div id="deftransfer-controls" style="position:fixed;right:12px;top:10px;
font:13px system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;color:#333;
background:rgba(255,255,255,.9);padding:2px 6px;border-radius:4px">
<label title="poses per second when playing">speed <input id="deftransfer-fps" type="number"
min="0.1" max="{max_fps}" step="any" value="{fps}" style="width:4.5em"> fps</label>
<label style="margin-left:.6em"><input id="deftransfer-loop" type="checkbox" checked> loop</label>
</div>
<script>
(function () {{
  if (!window.Plotly) return;
  const gd = document.getElementById('deftransfer-plot');
  const names = {names};
  const fps = document.getElementById('deftransfer-fps');
  const loop = document.getElementById('deftransfer-loop');
  let playing = false;
  const ms = () => {{
    const f = parseFloat(fps.value);
    return 1000 / (f > 0 ? Math.min(f, {max_fps}) : {fps});
  }};
  const options = from => ({{frame: {{duration: ms(), redraw: true}}, transition: {{duration: 0}},
                            mode: 'immediate', fromcurrent: from}});
  fps.addEventListener('change', () => {{
    Plotly.relayout(gd, {{'updatemenus[0].buttons[0].args[1].frame.duration': ms()}});
    if (playing) Plotly.animate(gd, null, options(true)).catch(() => {{}});
  }});
  gd.on('plotly_buttonclicked', e => {{ playing = e.button.label.indexOf('Play') >= 0; }});
  gd.on('plotly_sliderchange', e => {{ if (e.interaction) playing = false; }});
  gd.on('plotly_animated', () => {{
    // (after plotly has finished this animation: a new one started from its
    // 'animated' event is dropped)
    if (playing && loop.checked) {{
      setTimeout(() => Plotly.animate(gd, names, options(false)).catch(() => {{}}), 0);
    }}
    else playing = false;
  }});
}})();
</script>""".replace("{max_fps}", str(_MAX_FPS))


_BLENDSHAPE_SCRIPT = """
(function () {
  function floats(b64) {
    var s = atob(b64), u = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return new Float32Array(u.buffer);
  }
  var n = %(n)d, base = floats(%(base)s), delta = floats(%(delta)s);
  var cur = Float64Array.from(base), weight = new Float64Array(%(count)d), pending = false;
  function draw() {
    pending = false;
    var x = new Float32Array(n), y = new Float32Array(n), z = new Float32Array(n);
    for (var i = 0; i < n; i++) { x[i] = cur[3*i]; y[i] = cur[3*i+1]; z[i] = cur[3*i+2]; }
    var div = document.getElementById(%(div)s);
    if (window.Plotly && div) Plotly.restyle(div, {x: [x], y: [y], z: [z]}, [0]);
  }
  function set(k, w) {
    var d = w - weight[k], o = 3 * n * k;
    weight[k] = w;
    for (var i = 0; i < 3 * n; i++) cur[i] += d * delta[o + i];
    document.getElementById("dt-w" + k).textContent = w.toFixed(2);
    if (!pending) { pending = true; requestAnimationFrame(draw); }
  }
  var sliders = document.querySelectorAll("input.dt-shape");
  sliders.forEach(function (el) {
    el.addEventListener("input", function () { set(+el.dataset.k, el.value / 100); });
  });
  document.getElementById("dt-reset").addEventListener("click", function () {
    sliders.forEach(function (el) { el.value = 0; set(+el.dataset.k, 0); });
  });
})();
"""


def blendshapes_html(
    *,
    V_target: np.ndarray,
    F_target: np.ndarray,
    shapes: np.ndarray,
    names: Sequence[str],
    title: str = "Blendshapes",
    links: Sequence[tuple[str, str]] = (),
    summary: str = "",
    frame: np.ndarray | None = None,
) -> str:
    """A page to mix independent shapes: the target, and a grid with a weight slider per shape.

    The mesh shown is ``V_target + sum_k w_k (shapes[k] - V_target)`` for the
    weights ``w_k`` in [0, 1] of the sliders (the blendshape model a glb's morph
    targets follow); the axes cover every shape at full weight. ``links`` (label,
    href) and ``summary`` are listed under the grid, so the page can be a
    results folder's index.

    Parameters
    ----------
    V_target : (n, 3) float array
        The neutral target (all weights 0).
    F_target : (m, 3) int array
        Its triangles.
    shapes : (P, n, 3) float array
        The target in every shape.
    names : sequence of P str
        Shape names, shown on the sliders.
    frame : (3, 3) float array, optional
        The rotation of the rest-pose similarity (source -> target frame): the
        target is drawn turned back by it, so it is seen from the source's front;
        hovering gives the neutral target's true coordinates.

    Returns
    -------
    str
        The HTML page; write it beside ``plotly.min.js`` (:func:`write_plotly_js`).

    Raises
    ------
    PoseError
        If the shapes and names do not agree in count or vertex count.
    MeshError
        If an array is malformed.
    """
    import base64

    V = _vertices(V_target, "V_target")
    F = _faces(F_target, len(V), "F_target")
    S = np.asarray(shapes)
    names = [str(n) for n in names]
    if S.ndim != 3 or S.shape[1:] != V.shape or len(S) != len(names) or not len(S):
        raise PoseError(f"shapes: expected a (P, {len(V)}, 3) array and P names (P >= 1), "
                        f"got shape {S.shape} and {len(names)} names")
    S = _vertices(S.reshape(-1, 3), "shapes").reshape(S.shape)
    R = _frame(frame)
    P0 = _plot_coords(_turned(V, R)).astype(np.float32)
    D = (_plot_coords(_turned(S, R)).astype(np.float32) - P0[None]).astype("<f4")
    side = _Side([P0], [P0])
    lo, hi = _extent(P0, *(P0 + D))
    pad = 0.03 * max(float(np.max(hi - lo)), 1e-12)
    data = [_mesh(P0, F, name="target", color=TARGET_COLOR, light=side.light(),
                  customdata=None if R is None else V,
                  hovertemplate=side.hover("target", true_all=R is not None,
                                           note="" if R is None else "<br><i>neutral</i>"))]
    layout = _layout(title, f"{_count(len(names), 'shape')}; {len(V):,} vertices, "
                     f"{_count(len(F), 'triangle')}", _scene(side, (lo - pad, hi + pad)))
    sliders = "".join(
        f'<label class="dt-cell"><span class="dt-name">{_escape(name)}</span>'
        f'<input class="dt-shape" type="range" min="0" max="100" value="0" data-k="{k}" '
        f'aria-label="{_escape(name)}"><span class="dt-val" id="dt-w{k}">0.00</span></label>'
        for k, name in enumerate(names)
    )
    paragraphs = "".join(f"<p>{_escape(p.strip())}</p>" for p in summary.split("\n\n")
                         if p.strip())
    items = "".join(f'<li><a href="{_escape(h)}">{_escape(label)}</a></li>' for label, h in links)
    script = _BLENDSHAPE_SCRIPT % {
        "div": json.dumps(DIV_ID), "n": len(V), "count": len(names),
        "base": json.dumps(base64.b64encode(P0.astype("<f4").tobytes()).decode()),
        "delta": json.dumps(base64.b64encode(D.tobytes()).decode()),
    }
    panel = (
        "<style>.dt-grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(9.5rem,1fr));"
        "gap:.35rem .75rem}.dt-cell{display:flex;flex-direction:column;font-size:12px}"
        ".dt-name{overflow:hidden;text-overflow:ellipsis;white-space:nowrap}"
        ".dt-cell input{width:100%}.dt-val{color:#777;font-variant-numeric:tabular-nums}"
        ".dt-panel ul{list-style:none;padding:0}.dt-panel li a{color:#1f5fb4}</style>"
        f"<h2 style=\"font-size:1rem;margin:.2rem 0 .6rem\">Shape weights</h2>"
        f'<div class="dt-grid">{sliders}</div>'
        '<p><button id="dt-reset" type="button">Reset all to 0</button></p>'
        f"{paragraphs}<ul>{items}</ul><script>{script}</script>"
    )
    return _html(title, data, layout, panel=panel)


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for name in names:
        k = seen.get(name, 0)
        seen[name] = k + 1
        out.append(name if k == 0 else f"{name} #{k + 1}")
    return out


#: Pages of a results site; a pose page never takes one of these names.
SITE_PAGES = ("index", "correspondence", "animation", "reference")
_SITE_PAGE_LIKE = re.compile("(?:" + "|".join(SITE_PAGES) + ")(?:-pose)*", re.IGNORECASE)
#: Longest page name kept as it is (file systems allow 255 bytes, with room for ".html").
_MAX_PAGE_STEM = 120


def page_name(name: str) -> str:
    """The file name of the page of a pose called ``name``: a safe, relative link.

    Letters, digits, ``-`` and ``_`` (and ``.`` after the first character) are kept;
    every other character becomes ``~`` and two hex digits per UTF-8 byte, so the
    name can form no URL scheme (``javascript:``), query (``?``), fragment (``#``) or
    escape (``%``), and no hidden file. Distinct names give distinct pages, and no
    pose page takes a site page's name: ``index`` gets ``index-pose.html``,
    ``index-pose`` gets ``index-pose-pose.html``. Very long names are shortened
    and end in a hash of the whole name.

    Examples
    --------
    >>> page_name("horse-01")
    'horse-01.html'
    >>> page_name("javascript:alert(1)")
    'javascript~3aalert~281~29.html'
    >>> page_name("index"), page_name("index-pose")
    ('index-pose.html', 'index-pose-pose.html')
    """
    out = []
    for i, ch in enumerate(str(name)):
        if ch.isascii() and (ch.isalnum() or ch in "-_" or (ch == "." and i > 0)):
            out.append(ch)
        else:
            out.append("".join(f"~{b:02x}" for b in ch.encode("utf-8", "surrogatepass")))
    stem = "".join(out) or "~"
    if _SITE_PAGE_LIKE.fullmatch(stem):
        stem += "-pose"
    if len(stem) > _MAX_PAGE_STEM:  # "~h" cannot come from the escapes above
        digest = hashlib.sha1(str(name).encode("utf-8", "surrogatepass")).hexdigest()[:16]
        stem = stem[: _MAX_PAGE_STEM - 18] + "~h" + digest
    return stem + ".html"


_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*:")


def _relative_link(href: str) -> str:
    """``href`` if it is a relative file path (no scheme, query, fragment, escape)."""
    href = str(href)
    parts = href.replace("\\", "/").split("/")
    if (not href or _SCHEME.match(href) or href.startswith("/") or any(c in href for c in "?#%\\")
            or ".." in parts or any(ord(c) < 32 for c in href)):
        raise ValueError(f"{href!r} is not a relative file path; links must name a file")
    return href


def index_html(*, title: str, links: Sequence[tuple[str, str]], summary: str = "") -> str:
    """A small hub page linking the other pages of a results folder.

    Parameters
    ----------
    title : str
        Page heading.
    links : sequence of (label, href) pairs
        Link text and relative address, e.g. ``("Animation", "animation.html")``;
        shown in the given order.
    summary : str
        Text shown under the heading; blank lines separate paragraphs.

    Returns
    -------
    str
        The HTML page (self-contained; no scripts, no external CSS).

    Raises
    ------
    ValueError
        If a link is not a relative file path (see :func:`page_name`).

    Examples
    --------
    >>> page = index_html(title="Results", links=[("Pose 1", "pose-1.html")])
    >>> '<a href="pose-1.html">Pose 1</a>' in page
    True
    """
    paragraphs = [p.strip() for p in str(summary).split("\n\n") if p.strip()]
    body = "".join(
        "<p>" + "<br>".join(_escape(line) for line in p.splitlines()) + "</p>\n"
        for p in paragraphs
    )
    items = "".join(
        f'<li><a href="{_escape(_relative_link(href))}">{_escape(label)}</a></li>\n'
        for label, href in links
    )
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        f"{_GENERATOR}\n"
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_escape(title)}</title>\n"
        "<style>\n"
        "body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;"
        "max-width:44rem;margin:2.5rem auto;padding:0 1.25rem;color:#222;line-height:1.5}\n"
        "h1{font-size:1.6rem;font-weight:600;margin-bottom:.5rem}\n"
        "p{color:#444}\n"
        "ul{list-style:none;padding:0;margin-top:1.5rem}\n"
        "li{border-top:1px solid #e4e6ea}\n"
        "li:last-child{border-bottom:1px solid #e4e6ea}\n"
        "a{display:block;padding:.6rem .25rem;color:#1f5fb4;text-decoration:none}\n"
        "a:hover{background:#f3f6fb;text-decoration:underline}\n"
        "footer{margin-top:2rem;font-size:.85rem;color:#777}\n"
        "</style>\n</head>\n<body>\n"
        f"<h1>{_escape(title)}</h1>\n{body}<ul>\n{items}</ul>\n"
        "<footer>Previews made by deftransfer (deformation transfer, Sumner &amp; "
        "Popović 2004). Pages need <code>plotly.min.js</code> in this folder.</footer>\n"
        "</body>\n</html>\n"
    )
