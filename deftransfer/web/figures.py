"""Plotly figure parts from plain arrays: scenes, cameras, traces, hover templates, colours
(the correspondence's own colours: :mod:`.pair_colors`).

Everything here is a plain ``dict`` or ``list`` for plotly.js; the pages
(:mod:`.pages`, :mod:`.picker`) assemble them and :mod:`.templates` writes them into
HTML. Nothing here imports plotly.

Axes
----
Meshes are assumed Y-up (as the Sumner & Popovic data are). plotly's turntable
rotation always keeps the scene's *z* axis up, so the data are drawn with plot
axes (x, y, z) = data (z, x, y) (:func:`plot_coords`), a cyclic permutation (a
rotation: nothing is mirrored) that puts data y upright. Axis titles and hover
labels give data names and values, so the reader never sees the swap (the
layout's ``scene.camera.up`` is plot +z, which is data +y).

Side by side
------------
The source and the target of a pose or correspondence page share one 3D scene
(:class:`Side`), so rotating the view turns both by the same angle and they keep
one scale: the target stays where it is and the source is drawn shifted along
the longer horizontal axis (x or z) to its left, with a gap. The camera looks
along the shorter horizontal axis, which for an animal or a standing figure is a
side or front view, slightly from above. The marker picker gives each mesh its
own scene instead (:func:`own_scene`), with a three-quarter view.

Hover
-----
Hovering a vertex shows the mesh, the vertex index (plotly's ``pointNumber``) and
its position in data coordinates, read from the plot's axes or, for a mesh drawn
shifted or turned, from ``customdata`` (:meth:`Side.hover`, :func:`vertex_hover`).

Shading
-------
Meshes are smooth-shaded (``flatshading=False``): plotly's flat shading relies on
screen-space derivatives and renders with blotchy lighting on software WebGL
(SwiftShader), which is what headless and many remote machines use.

Size
----
Positions are float32 and triangles uint16 (uint32 above 65535 vertices), which
plotly stores as base64 typed arrays; the vertex index on hover is plotly's
``pointNumber``, so no per-vertex text is stored.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import MarkerError
from ..validate import checked_faces, checked_index_pairs, checked_rotation, checked_vertices

__all__ = [
    "COLOR_RANGE",
    "DATA_NAMES",
    "FONT",
    "FULL_MARKER_LABELS",
    "GAP",
    "LIGHTING",
    "OVERLAY_COLOR",
    "PENDING_MARKER_COLOR",
    "PLOT_AXES",
    "PLOT_LETTER",
    "SELECTED_MARKER_COLOR",
    "SOURCE_COLOR",
    "SOURCE_MARKER_COLOR",
    "TARGET_COLOR",
    "TARGET_MARKER_COLOR",
    "UNMATCHED_COLOR",
    "Side",
    "axis",
    "compact_faces",
    "coords_template",
    "count",
    "decimals",
    "extent",
    "floor_extent",
    "frame_rotation",
    "hex_colors",
    "layout",
    "marker_labels",
    "marker_trace",
    "mesh_trace",
    "own_scene",
    "page_faces",
    "page_markers",
    "page_pair",
    "page_vertices",
    "plot_coords",
    "scene",
    "turned",
    "vertex_hover",
]

#: Colour of target triangles that no source triangle is paired with.
UNMATCHED_COLOR = "#ff00ff"
SOURCE_COLOR = "#8fa9cc"
TARGET_COLOR = "#e0b383"
#: The deformed source drawn as a shell over the target (correspondence page).
OVERLAY_COLOR = "#3f6fc0"
SOURCE_MARKER_COLOR = "#17407e"
TARGET_MARKER_COLOR = "#7a2e00"
#: The picker's selected pair and the first end of a new one.
SELECTED_MARKER_COLOR = "#e0115f"
PENDING_MARKER_COLOR = "#10a37f"
#: Centroid colours use this part of each RGB channel: bright enough to shade, and
#: never as saturated as UNMATCHED_COLOR.
COLOR_RANGE = (0.22, 0.85)
LIGHTING = {"ambient": 0.32, "diffuse": 0.68, "specular": 0.15, "roughness": 0.55,
            "fresnel": 0.05}
FONT = "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif"
#: The gap between the side-by-side meshes, as a fraction of the longer one.
GAP = 0.15
#: Above this many markers, the points are labelled with their index only (the full
#: "k: s→t" label stays in the hover text), or the labels would cover the meshes.
FULL_MARKER_LABELS = 30

# The data axis drawn on plot x, y, z; its name; the plot axis that shows data x, y, z.
PLOT_AXES = [2, 0, 1]
DATA_NAMES = "zxy"
PLOT_LETTER = "yzx"


# --------------------------------------------------------------------------------------
# Coordinates and extents


def plot_coords(V: np.ndarray) -> np.ndarray:
    """Data positions ``(..., 3)`` in plot axis order (plot x, y, z = data z, x, y).

    Examples
    --------
    >>> plot_coords(np.array([1.0, 2.0, 3.0])).tolist()
    [3.0, 1.0, 2.0]
    """
    return np.ascontiguousarray(V[..., PLOT_AXES])


def page_vertices(V: np.ndarray, name: str) -> np.ndarray:
    """Checked vertices ``V`` (:func:`~deftransfer.validate.checked_vertices`) as a page
    draws them: float32."""
    return checked_vertices(V, name, np.float32)


def page_faces(F: np.ndarray, n: int, name: str) -> np.ndarray:
    """Checked triangles of ``n`` vertices, as compact as a page can take them."""
    return compact_faces(checked_faces(F, n, name), n)


def page_pair(
    *, V_source: np.ndarray, F_source: np.ndarray, V_target: np.ndarray, F_target: np.ndarray,
    source: str = "V_source",
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A source and a target mesh checked and as a page draws them
    (:func:`page_vertices`, :func:`page_faces`); ``source`` names the source's vertices
    in an error."""
    Vs = page_vertices(V_source, source)
    Fs = page_faces(F_source, len(Vs), "F_source")
    Vt = page_vertices(V_target, "V_target")
    return Vs, Fs, Vt, page_faces(F_target, len(Vt), "F_target")


def page_markers(markers: np.ndarray | None, n_source: int, n_target: int) -> np.ndarray:
    """Checked ``(source vertex, target vertex)`` marker pairs of a page, (k, 2)."""
    return checked_index_pairs(markers, (n_source, n_target), "markers", MarkerError,
                               ("source vertex", "target vertex"))


def frame_rotation(frame: np.ndarray | None) -> np.ndarray | None:
    """The rotation target-frame meshes are drawn turned back by (None: the identity).

    Raises
    ------
    MeshError
        If ``frame`` is not a rotation matrix (:func:`deftransfer.validate.checked_rotation`).
    """
    R = checked_rotation(frame, "frame")
    return None if R is None or np.array_equal(R, np.eye(3)) else R


def turned(V: np.ndarray, R: np.ndarray | None) -> np.ndarray:
    """Target-frame positions ``(..., 3)`` in the source's frame: ``R^T x`` for each
    (``R`` None: as they are)."""
    return V if R is None else (V @ R).astype(V.dtype)


def compact_faces(F: np.ndarray, n: int) -> np.ndarray:
    """Triangles as uint16 for meshes up to 65535 vertices (half the page size), else uint32."""
    return F.astype(np.uint16 if n <= 0xFFFF else np.uint32)


def extent(*Vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lower and upper corner of the box around every given ``(..., 3)`` array."""
    lo = np.min([V.reshape(-1, 3).min(0) for V in Vs], axis=0).astype(np.float64)
    hi = np.max([V.reshape(-1, 3).max(0) for V in Vs], axis=0).astype(np.float64)
    return lo, hi


def floor_extent(size: np.ndarray) -> np.ndarray:
    """Box extents with none below 2% of the largest (a flat mesh still gets a box)."""
    size = np.asarray(size, dtype=np.float64)
    return np.maximum(size, 0.02 * max(float(size.max()), 1e-12))


def decimals(diagonal: float) -> int:
    """Decimals that show about 5 significant digits at a scale of ``diagonal``.

    Examples
    --------
    >>> decimals(1.0), decimals(250.0)
    (4, 2)
    """
    return int(np.clip(4 - np.floor(np.log10(max(diagonal, 1e-12))), 0, 9))


# --------------------------------------------------------------------------------------
# Hover templates


def coords_template(places: int, sources: Sequence[str] = ("y", "z", "x")) -> str:
    """``x …<br>y …<br>z …`` in data coordinates, each read from ``sources`` (the plot
    letter, or ``customdata`` or ``customdata[k]``) with ``places`` decimals."""
    return "<br>".join(f"{name} %{{{src}:.{places}f}}" for name, src in zip("xyz", sources,
                                                                            strict=True))


def vertex_hover(label: str, places: int, sources: Sequence[str] = tuple(PLOT_LETTER),
                 note: str = "") -> str:
    """The hover template of a mesh: ``label``, the vertex index, its position, ``note``.

    Examples
    --------
    >>> vertex_hover("source", 2)
    '<b>source</b> v %{pointNumber}<br>x %{y:.2f}<br>y %{z:.2f}<br>z %{x:.2f}<extra></extra>'
    """
    return (f"<b>{label}</b> v %{{pointNumber}}<br>" + coords_template(places, sources) + note
            + "<extra></extra>")


# --------------------------------------------------------------------------------------
# Scenes


class Side:
    """Where the source goes beside the target and where the camera looks from.

    Works in plot coordinates (z up). ``axis`` is the longer horizontal axis: the
    meshes are laid out along it and the camera looks along the other one
    (``view``) from its positive side; ``right`` is the sign of ``axis`` that
    points to screen-right, so the source (shifted by ``shift``) is on the left.

    Parameters
    ----------
    source, target : sequence of (..., 3) float arrays
        Every position of each mesh (in plot coordinates) the scene must show.
    """

    def __init__(self, source: Sequence[np.ndarray], target: Sequence[np.ndarray]) -> None:
        s_lo, s_hi = extent(*source)
        t_lo, t_hi = extent(*target)
        size = np.maximum(s_hi - s_lo, t_hi - t_lo)
        self.axis = 0 if size[0] >= size[1] else 1
        self.view = 1 - self.axis
        # Camera on +view looking at -view with z up: screen-right is -view x z.
        self.right = 1.0 if self.axis == 1 else -1.0
        a = self.axis
        gap = GAP * max(size[a], 1e-12)
        u_s = np.sort(self.right * np.array([s_lo[a], s_hi[a]]))
        u_t = np.sort(self.right * np.array([t_lo[a], t_hi[a]]))
        self.shift = float(self.right * (u_t[0] - gap - u_s[1]))
        lo = np.minimum(s_lo + np.eye(3)[a] * self.shift, t_lo)
        hi = np.maximum(s_hi + np.eye(3)[a] * self.shift, t_hi)
        self.box = floor_extent(hi - lo)
        self.decimals = decimals(float(np.linalg.norm(hi - lo)))

    @property
    def data_axis(self) -> int:
        """The data axis (0, 1, 2 for x, y, z) the source is shifted along."""
        return PLOT_AXES[self.axis]

    def shifted(self, P: np.ndarray) -> np.ndarray:
        """Plot positions ``(..., 3)`` moved to the source's place."""
        W = P.copy()
        W[..., self.axis] += np.float32(self.shift)
        return W

    def aspect(self) -> np.ndarray:
        """Box proportions as plotly's ``aspectmode="data"`` computes them."""
        return self.box / np.cbrt(np.prod(self.box))

    def camera(self) -> dict:
        """plotly's ``scene.camera``: a side view from a little above and in front."""
        r = self.aspect()
        # Far enough to see the whole box in a landscape window (plotly's 45 degree
        # vertical field of view).
        dist = 1.2 * max(r[self.axis] / 1.6, r[2]) + 0.5 * r[self.view]
        eye = np.zeros(3)
        eye[self.view] = 1.0
        eye[2] = 0.22
        eye[self.axis] = -0.18 * self.right
        eye *= dist / np.linalg.norm(eye)
        return _camera(eye)

    def light(self) -> dict:
        """A far-away light (nearly directional), on the camera's side and above."""
        pos = np.zeros(3)
        pos[self.view] = 1.0
        pos[2] = 1.2
        pos[self.axis] = -0.6 * self.right
        return _light(pos)

    def hover(self, label: str, *, true_axis: bool = False, true_all: bool = False,
              note: str = "") -> str:
        """A vertex hover template; ``true_axis`` reads the shifted coordinate from customdata,
        ``true_all`` every coordinate (``customdata[0..2]``, of a mesh drawn turned)."""
        return vertex_hover(label, self.decimals, self.sources(true_axis, true_all), note)

    def coords(self, true_axis: bool = False, true_all: bool = False) -> str:
        """``x …<br>y …<br>z …`` in data coordinates (see :meth:`hover`)."""
        return coords_template(self.decimals, self.sources(true_axis, true_all))

    def sources(self, true_axis: bool = False, true_all: bool = False) -> list[str]:
        """Where the hover reads data x, y and z from."""
        if true_all:
            return [f"customdata[{d}]" for d in range(3)]
        return ["customdata" if (true_axis and d == self.data_axis) else PLOT_LETTER[d]
                for d in range(3)]


def _camera(eye: np.ndarray) -> dict:
    return {
        "up": {"x": 0, "y": 0, "z": 1},
        "center": {"x": 0, "y": 0, "z": 0},
        "eye": {c: round(float(e), 4) for c, e in zip("xyz", eye, strict=True)},
        "projection": {"type": "perspective"},
    }


def _light(pos: np.ndarray) -> dict:
    # plotly caps each coordinate at 1e5.
    pos = pos * (1e5 / np.abs(pos).max())
    return {c: round(float(v), 1) for c, v in zip("xyz", pos, strict=True)}


def axis(title: str, rng: Sequence[float] | None = None) -> dict:
    """A scene axis titled ``title`` (a data axis name), fixed to ``rng`` if given."""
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


def scene(side: Side, ranges: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The 3D scene: axes titled with data names, equal aspect, the side camera.

    With ``ranges`` (plot coordinates) the axes are fixed to them, with the
    proportions ``aspectmode="data"`` would give, so nothing moves between frames
    (``side.box`` becomes their extent).
    """
    if ranges is not None:
        side.box = floor_extent(ranges[1] - ranges[0])
    out = {"camera": side.camera(), "dragmode": "turntable"}
    if ranges is None:
        out["aspectmode"] = "data"
        for a, c in enumerate("xyz"):
            out[c + "axis"] = axis(DATA_NAMES[a])
    else:
        out["aspectmode"] = "manual"
        out["aspectratio"] = {c: float(r) for c, r in zip("xyz", side.aspect(), strict=True)}
        for a, c in enumerate("xyz"):
            out[c + "axis"] = axis(DATA_NAMES[a], (ranges[0][a], ranges[1][a]))
    return out


def own_scene(P: np.ndarray, domain: tuple[float, float]) -> tuple[dict, dict]:
    """A scene for one mesh alone (plot coordinates, z up): equal aspect, a 3/4 side view.

    Used by the marker picker, which gives each mesh its own scene in a part
    ``domain`` (paper x from, to) of the figure.

    Returns
    -------
    scene : dict
        The scene layout.
    light : dict
        The light position (far away, on the camera's side).
    """
    lo, hi = extent(P)
    box = floor_extent(hi - lo)
    r = box / np.cbrt(np.prod(box))
    axis_ = 0 if box[0] >= box[1] else 1  # the longer horizontal axis
    view = 1 - axis_
    # Far enough to see the whole mesh in a half-width scene (plotly's 45 degree field).
    dist = 1.7 * max(r[axis_], r[2]) + 0.6 * r[view]
    eye = np.zeros(3)
    eye[view], eye[axis_], eye[2] = 1.0, 0.35, 0.3
    eye *= dist / np.linalg.norm(eye)
    light = np.zeros(3)
    light[view], light[axis_], light[2] = 1.0, 0.5, 1.2
    out = {
        "domain": {"x": list(domain), "y": [0.0, 1.0]},
        "aspectmode": "data",
        "dragmode": "turntable",
        "camera": _camera(eye),
    }
    for a, c in enumerate("xyz"):
        out[c + "axis"] = axis(DATA_NAMES[a])
    return out, _light(light)


def layout(title: str, subtitle: str, scene_: dict, *, bottom: int = 0) -> dict:
    """A page's figure layout: the escaped title (and subtitle, plotly markup), one scene."""
    import html

    return {
        "template": "none",
        "title": {"text": f"{html.escape(title)}<br><sup>{subtitle}</sup>" if subtitle
                  else html.escape(title), "x": 0.02, "xanchor": "left"},
        "font": {"family": FONT, "size": 13, "color": "#222"},
        "paper_bgcolor": "#ffffff",
        "margin": {"l": 0, "r": 0, "t": 60, "b": bottom},
        "legend": {"x": 0.99, "xanchor": "right", "y": 0.99, "bgcolor": "rgba(255,255,255,0.8)"},
        "hoverlabel": {"bgcolor": "#ffffff", "font": {"size": 12}},
        "scene": scene_,
    }


# --------------------------------------------------------------------------------------
# Traces


def mesh_trace(V: np.ndarray, F: np.ndarray, *, name: str, hovertemplate: str, light: dict,
               color: str | None = None, facecolor: list[str] | None = None,
               vertexcolor: list[str] | None = None, intensity: dict | None = None,
               customdata: np.ndarray | None = None, opacity: float = 1.0,
               visible: bool = True) -> dict:
    """A smooth-shaded ``mesh3d`` trace of plot positions ``V`` and compact faces ``F``.

    ``intensity`` is ``{"intensity": values, "colorscale": ..., "colorbar": ...}``
    (a heat map with its scale shown); with per-face or per-vertex colours ``color``
    only paints the legend swatch.
    """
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
        "lighting": LIGHTING,
        "lightposition": light,
        "hovertemplate": hovertemplate,
        "showlegend": True,
        "showscale": False,
    }
    per_element = facecolor is not None or vertexcolor is not None or intensity is not None
    trace["color"] = "#9a9a9a" if per_element else color
    if facecolor is not None:
        trace["facecolor"] = facecolor
    if vertexcolor is not None:
        trace["vertexcolor"] = vertexcolor
    if intensity is not None:
        trace.update(intensity, showscale=True)
    if customdata is not None:
        trace["customdata"] = customdata
    if opacity < 1.0:
        trace["opacity"] = opacity
    if not visible:
        trace["visible"] = False
    return trace


def marker_trace(P: np.ndarray, labels: list[str], *, name: str, color: str, side: Side,
                 true_axis: np.ndarray | None = None, true_all: np.ndarray | None = None,
                 visible: bool = True) -> dict:
    """Marker pairs as labelled points (``k: s→t``, or ``k`` above
    :data:`FULL_MARKER_LABELS` markers) on one mesh, the full label on hover.

    ``true_axis`` (the shifted coordinate) or ``true_all`` (every coordinate) are the
    true positions hover shows for a mesh drawn shifted or turned.
    """
    shown = labels if len(labels) <= FULL_MARKER_LABELS else [str(k) for k in range(len(labels))]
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


def marker_labels(markers: np.ndarray) -> list[str]:
    """``k: s→t`` for each marker pair ``(s, t)``."""
    return [f"{k}: {s}→{t}" for k, (s, t) in enumerate(np.asarray(markers).tolist())]


# --------------------------------------------------------------------------------------
# Colours and words


def hex_colors(rgb: np.ndarray) -> list[str]:
    """``#rrggbb`` strings from an (m, 3) array of RGB in [0, 1].

    Examples
    --------
    >>> hex_colors(np.array([[1.0, 0.5, 0.0]]))
    ['#ff8000']
    """
    c = np.clip(np.round(np.asarray(rgb) * 255.0), 0, 255).astype(np.uint32)
    packed = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
    return np.char.mod("#%06x", packed).tolist()


def count(n: int, what: str) -> str:
    """``n`` (with thousands separators) and ``what``, plural unless n is 1.

    Examples
    --------
    >>> count(1, "pose"), count(1200, "triangle")
    ('1 pose', '1,200 triangles')
    """
    return f"{n:,} {what}" + ("" if n == 1 else "s")
