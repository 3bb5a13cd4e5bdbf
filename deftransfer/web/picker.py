"""The marker picker page (``deftransfer markers``), from plain arrays.

One standalone HTML page that loads ``plotly.min.js`` from its own folder (as
every page of :mod:`deftransfer.web` does), so it works offline from ``file://``.
It shows the two rest meshes side by side, each in its own 3D scene with its own
camera, and lets the user build the marker list by clicking:

- hovering a mesh shows the vertex under the cursor and rings it: the corner
  nearest the cursor of the front-most triangle under it, which the page works
  out from the scene's camera (as plotly's depth-tested pick buffer would, without
  drawing the scene again on every move of the mouse);
- a click on one mesh then on the other adds a pair (source first in the file,
  whichever was clicked first); pairs are numbered on both meshes and listed;
  a pair is selected by its row, by Shift+click on its label (or a plain click on a
  label with no vertex under it: a click on a mesh always picks the vertex under
  the cursor), and then a click on a vertex moves that end of it; Delete removes
  it; Ctrl+Z undoes; the labels are placed so that none overlaps another;
- each mesh's parts (:func:`picker_parts`: the file's named parts, else its connected
  pieces) are listed with a toggle each for showing and for picking; small parts
  enclosed by a larger surface (a head's eyes, teeth, tongue, lashes) start shown but
  not pickable, so a click lands on the skin;
- with a plane of mirror symmetry on both meshes (computed by the caller, see
  :func:`deftransfer.symmetry.mirror_symmetry`), M adds the mirror image of the
  selected pair and Shift+M of every pair that has none yet;
- "Save" downloads ``markers.yml`` (0-based indices, source first, the format
  :func:`deftransfer.io.read_markers` reads); the page says where to put it;
- with a :class:`Guide` (``deftransfer markers --template arkit``: the template's 68
  landmarks), the source's landmarks are drawn from the start and the page asks for the
  target's counterpart of each in turn ("Click the target's right mouth corner (49 of
  68)"): a click on the target pairs it, N skips it, the list shows which are placed,
  skipped and left (a row makes its landmark the one asked for); everything else (moving
  an end, mirror, undo, the warnings) works as without it, and the saved file names each
  landmark in its comment.

The page computes nothing but the display: positions, mirror maps and the
initial markers are given. Its behaviour is ``static/picker.js`` (which also says
how it keeps up on software WebGL), its layout ``static/picker.html`` and
``picker.css``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ..errors import MeshError
from ..geometry import vertex_components
from ..mesh import Parts
from ..settings import INNER_PART_SIZE
from . import figures as fg
from .templates import DIV_ID, Markup, figure_dict, fill, fill_each, plot_page

__all__ = ["Guide", "PickerParts", "markers_html", "picker_parts"]


@dataclasses.dataclass(frozen=True)
class Guide:
    """Source landmarks that the picker asks for on the target, one after another.

    Attributes
    ----------
    vertices : sequence of int
        Each landmark's source vertex.
    names : sequence of str
        Each landmark's name, as the page asks for it ("right mouth corner").
    order : sequence of int, optional
        The order to ask in (landmark indices, each once); by default as given.
    """

    vertices: Sequence[int]
    names: Sequence[str]
    order: Sequence[int] | None = None

    def page_data(self, n_source: int) -> dict:
        """What picker.js reads (``PAGE.picker.guide``), checked against the source.

        Raises
        ------
        MeshError
            A vertex out of range, or names or order that do not match the vertices.
        """
        v = np.asarray(self.vertices)
        if v.ndim != 1 or (len(v) and (v.dtype.kind not in "iu" or v.min() < 0
                                       or v.max() >= n_source)):
            raise MeshError(f"guide: expected landmark vertices of the source's {n_source}, "
                            f"got {v.dtype} {v.shape}")
        if len(set(v.tolist())) != len(v) or len(self.names) != len(v):
            raise MeshError(f"guide: {len(v)} landmarks need as many distinct vertices and "
                            f"names (got {len(set(v.tolist()))} and {len(self.names)})")
        order = list(range(len(v))) if self.order is None else [int(i) for i in self.order]
        if sorted(order) != list(range(len(v))):
            raise MeshError(f"guide: the order must list each of the {len(v)} landmarks once")
        return {"vertices": v.tolist(), "names": [str(n) for n in self.names], "order": order}


#: The colour of a guide's landmarks not placed yet (the one asked for is the pending
#: colour).
LANDMARK_COLOR = "#8c939d"


def markers_html(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    markers: np.ndarray | None = None,
    mirror_source: np.ndarray | None = None,
    mirror_target: np.ndarray | None = None,
    source_name: str = "source",
    target_name: str = "target",
    save_hint: str = "",
    warnings: Sequence[str] = (),
    title: str = "Pick markers",
    frame: np.ndarray | None = None,
    parts_source: Parts | None = None,
    parts_target: Parts | None = None,
    guide: Guide | None = None,
) -> str:
    """The marker picker page for a source and a target rest mesh.

    Parameters
    ----------
    V_source, V_target : (n_s, 3) and (n_t, 3) float arrays
    F_source, F_target : (m_s, 3) and (m_t, 3) int arrays
    markers : (k, 2) int array, optional
        Marker pairs ``(source vertex, target vertex)`` to start from (a file to fix).
    mirror_source, mirror_target : (n_s,) and (n_t,) int arrays, optional
        The vertex each vertex mirrors to (:attr:`deftransfer.symmetry.Symmetry.mirror`);
        the mirror helper is offered only when both are given.
    source_name, target_name : str
        Shown above the meshes and written into the saved file's header.
    save_hint : str
        Where to put the saved file and what to run next, shown beside Save.
    warnings : sequence of str
        What looks wrong in the given markers (:func:`deftransfer.diagnostics.marker_findings`),
        shown above the meshes.
    title : str
        Page title.
    frame : (3, 3) float array, optional
        The rotation of the rest-pose similarity (source -> target frame), e.g. fitted to
        the given markers: the target is drawn turned back by it, so both meshes are seen
        from the source's front; its hover gives the file's own positions, and says so.
    parts_source, parts_target : Parts, optional
        The meshes' named parts (:attr:`deftransfer.mesh.Mesh.parts`); without them the
        page lists each mesh's connected pieces (:func:`picker_parts`).
    guide : Guide, optional
        Source landmarks to ask for on the target in turn (the template's).

    Returns
    -------
    str
        The picker page; write it beside ``plotly.min.js``
        (:func:`deftransfer.web.write_plotly_js`).

    Raises
    ------
    MeshError, MarkerError
        If an array has the wrong shape or an index is out of range.
    """
    Vs, Fs, Vt, Ft = fg.page_pair(V_source=V_source, F_source=F_source, V_target=V_target,
                                  F_target=F_target)
    M = fg.page_markers(markers, len(Vs), len(Vt))
    mirror = None
    if mirror_source is not None and mirror_target is not None:
        mirror = {"source": _mirror(mirror_source, len(Vs), "mirror_source"),
                  "target": _mirror(mirror_target, len(Vt), "mirror_target")}
    header = [
        "deftransfer markers: 0-based vertex indices, source first",
        f"source: {source_name} ({len(Vs)} vertices)",
        f"target: {target_name} ({len(Vt)} vertices)",
    ]
    parts = {side: picker_parts(V, F, named, marked=M[:, c])
             for side, V, F, named, c in (("source", Vs, Fs, parts_source, 0),
                                          ("target", Vt, Ft, parts_target, 1))}
    picker = {
        "markers": M.tolist(), "mirror": mirror, "n": {"source": len(Vs), "target": len(Vt)},
        "parts": {side: dataclasses.asdict(p) | {"of_triangle": p.of_triangle.tolist()}
                  for side, p in parts.items()},
        "header": "".join(f"# {h}\n" for h in header),
        "guide": None if guide is None else guide.page_data(len(Vs)),
        "colors": {"source": fg.SOURCE_MARKER_COLOR, "target": fg.TARGET_MARKER_COLOR,
                   "selected": fg.SELECTED_MARKER_COLOR, "pending": fg.PENDING_MARKER_COLOR,
                   "landmark": LANDMARK_COLOR},
    }
    R = fg.frame_rotation(frame)
    figure = _picker_figure(fg.plot_coords(Vs), Fs, fg.plot_coords(fg.turned(Vt, R)), Ft,
                            true_target=None if R is None else Vt)
    notes = fill_each("picker-warning.html", [{"text": w} for w in warnings])
    body = fill("picker.html", title=title, div=DIV_ID, save_hint=save_hint,
                warnings=fill("picker-warnings.html", items=notes) if notes else Markup(""),
                source_name=source_name, source_count=f"{len(Vs):,}",
                target_name=target_name, target_count=f"{len(Vt):,}")
    return plot_page(title=title, kind="picker", body=body,
                     figure=figure, styles=["picker.css"], scripts=["picker.js"],
                     data={"picker": picker})


@dataclasses.dataclass(frozen=True, eq=False)
class PickerParts:
    """The parts the picker lists for one mesh, and which start pickable.

    Attributes
    ----------
    names : list of str
        Each part's name (a named part's, or "piece 1", "piece 2"... by size).
    of_triangle : (m,) int array
        Every triangle's part.
    kind : str
        What the parts are: the file's "material", "group", "object"..., or "piece"
        (connected pieces, for a file that names no parts).
    pieces : list of int
        How many connected pieces each part holds (the ICT head's teeth: 32).
    triangles : list of int
        Each part's number of triangles.
    inner : list of bool
        Whether the part is small and enclosed (see :func:`picker_parts`): shown, but
        not pickable until the user ticks it.
    """

    names: list[str]
    of_triangle: np.ndarray
    kind: str
    pieces: list[int]
    triangles: list[int]
    inner: list[bool]


def picker_parts(V: np.ndarray, F: np.ndarray, parts: Parts | None = None, *,
                 marked: np.ndarray | None = None) -> PickerParts:
    """The parts of a mesh as the picker lists them, with the ones to start unpickable.

    The parts are the file's named parts, or, when it names none (or only one),
    its connected pieces, largest first. A connected piece is *inner* when it is
    small and enclosed by the largest piece (by area): its centroid lies inside that
    piece's convex hull and its RMS radius (about its centroid) is under
    ``INNER_PART_SIZE`` (0.4) of that piece's. On a whole head these are the
    eyeballs, teeth, tongue, lashes and eye fluids (the ICT head's: 0.07 to 0.17 of
    its skin, the gums and tongue 0.37), not an ear, a horn or a head that sticks out
    of a body. A part is inner when all its pieces are, unless a given marker
    (``marked``: vertex indices) lies on it. Names play no part in the rule, and it
    does not depend on the mesh's frame or units.

    Parameters
    ----------
    V : (n, 3) float array
    F : (m, 3) int array
    parts : Parts, optional
        The file's named parts.
    marked : (k,) int array, optional
        Vertices that carry markers already: their parts stay pickable.

    Returns
    -------
    PickerParts

    Examples
    --------
    >>> from deftransfer.mesh import Parts
    >>> V = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4],
    ...               [1, 1, 1], [1.5, 1, 1], [1, 1.5, 1]], float)
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3], [4, 5, 6]])
    >>> p = picker_parts(V, F, Parts(("skin", "eye"), np.array([0, 0, 0, 0, 1])))
    >>> p.names, p.inner
    (['skin', 'eye'], [False, True])
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64).reshape(-1, 3)
    _, of_vertex = vertex_components(len(V), F)
    piece = np.unique(of_vertex[F[:, 0]], return_inverse=True)[1].ravel() if len(F) else \
        np.zeros(0, np.int64)
    n_pieces = int(piece.max()) + 1 if len(F) else 0
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]),
                                axis=1)
    piece_area = np.bincount(piece, area, n_pieces)
    inner_piece = np.zeros(n_pieces, bool)
    if n_pieces > 1:
        inner_piece = _enclosed_pieces(V, F, piece, n_pieces, int(np.argmax(piece_area)))
    if parts is not None and len(parts.names) > 1 and len(parts.of_triangle) == len(F):
        names, of = list(parts.names), parts.of_triangle
        kind = parts.kind
    else:
        order = np.argsort(-piece_area, kind="stable")  # largest first
        rank = np.empty(n_pieces, np.int64)
        rank[order] = np.arange(n_pieces)
        names = [f"piece {k + 1}" for k in range(n_pieces)] if n_pieces > 1 else ["mesh"]
        of, kind = rank[piece], "piece"
    count = len(names)
    # A part is inner when every one of its pieces is (an empty part is not).
    outer_tris = np.bincount(of, ~inner_piece[piece], count)
    tris = np.bincount(of, minlength=count)
    inner = (tris > 0) & (outer_tris == 0)
    if marked is not None and len(marked):
        on = np.zeros(len(V), bool)
        on[np.asarray(marked, np.int64)] = True
        inner &= np.bincount(of, on[F].any(axis=1), count) == 0
    pieces = np.bincount(np.unique(of * max(n_pieces, 1) + piece) // max(n_pieces, 1),
                         minlength=count)
    return PickerParts(names=names, of_triangle=of, kind=kind, pieces=pieces.tolist(),
                       triangles=tris.tolist(), inner=inner.tolist())


def _enclosed_pieces(V: np.ndarray, F: np.ndarray, piece: np.ndarray, count: int,
                     main: int) -> np.ndarray:
    """Which connected pieces are small and inside the convex hull of piece ``main``."""
    from scipy.spatial import ConvexHull, QhullError

    of_vertex = np.full(len(V), -1, np.int64)
    of_vertex[F.ravel()] = np.repeat(piece, 3)
    used = np.flatnonzero(of_vertex >= 0)
    which = of_vertex[used]
    n = np.bincount(which, minlength=count)
    centroid = np.stack([np.bincount(which, V[used, d], count) for d in range(3)], axis=1) \
        / n[:, None]
    radius = np.sqrt(np.bincount(which, ((V[used] - centroid[which]) ** 2).sum(axis=1), count)
                     / n)
    try:
        hull = ConvexHull(V[used[which == main]])
    except QhullError:  # a flat or degenerate largest piece encloses nothing
        return np.zeros(count, bool)
    inside = (centroid @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1) < 0
    small = radius < INNER_PART_SIZE * radius[main]
    out = inside & small
    out[main] = False
    return out


def _mirror(mirror: np.ndarray, n: int, name: str) -> list[int]:
    m = np.asarray(mirror)
    if m.shape != (n,) or m.dtype.kind not in "iu" or (n and (m.min() < 0 or m.max() >= n)):
        raise MeshError(f"{name}: expected ({n},) vertex indices, got {m.dtype} {m.shape}")
    return m.tolist()


def _picker_figure(Ps: np.ndarray, Fs: np.ndarray, Pt: np.ndarray, Ft: np.ndarray, *,
                   true_target: np.ndarray | None = None) -> dict:
    """Two scenes, one mesh each (traces 0, 1), and their marker traces (2, 3), empty
    until the page's script fills them. (The scenes' titles are the page's, above them.)
    With ``true_target`` (the target drawn turned), its hover reads those positions."""
    scene_s, light_s = fg.own_scene(Ps, (0.0, 0.495))
    scene_t, light_t = fg.own_scene(Pt, (0.505, 1.0))
    data = []
    for P, F, name, scene, color, light in ((Ps, Fs, "source", "scene", fg.SOURCE_COLOR, light_s),
                                            (Pt, Ft, "target", "scene2", fg.TARGET_COLOR,
                                             light_t)):
        places = fg.decimals(float(np.linalg.norm(np.ptp(P, axis=0))))
        true = true_target if name == "target" else None
        hover = fg.vertex_hover(name, places) if true is None else fg.vertex_hover(
            name, places, [f"customdata[{d}]" for d in range(3)],
            "<br><i>drawn turned into the source's frame</i>")
        trace = fg.mesh_trace(P, F, name=name, color=color, light=light, customdata=true,
                              hovertemplate=hover)
        data.append({**trace, "scene": scene})
    for name, scene, color in (("source markers", "scene", fg.SOURCE_MARKER_COLOR),
                               ("target markers", "scene2", fg.TARGET_MARKER_COLOR)):
        # The pair numbers are the page's own labels (picker.js places them so that none
        # overlaps another, and they never catch a click): the trace draws the points.
        data.append({
            "type": "scatter3d", "name": name, "scene": scene, "mode": "markers",
            "x": [], "y": [], "z": [], "hovertext": [],
            # (plotly's default opacity for points of several sizes is 0.7, which sends
            # the whole scene through its transparency pass: a second full draw)
            "marker": {"size": 5, "color": color, "opacity": 1.0, "line": {"width": 0}},
            "hovertemplate": "<b>%{hovertext}</b><extra></extra>",
        })
    for scene in (scene_s, scene_t):
        # Few ticks, so that they stay apart in a small scene, and no axis titles (the
        # hover names the coordinates), so that nothing is drawn far beyond the box the
        # page fits each camera to (picker.js).
        for c in "xyz":
            scene[c + "axis"] |= {"nticks": 4, "tickfont": {"size": 10}, "title": {"text": ""}}
    layout = {
        "template": "none", "showlegend": False, "uirevision": "keep",
        "margin": {"l": 0, "r": 0, "t": 0, "b": 0},
        "font": {"family": fg.FONT, "size": 13, "color": "#222"},
        "hoverlabel": {"bgcolor": "#ffffff", "font": {"size": 12}},
        "scene": scene_s, "scene2": scene_t,
    }
    return figure_dict(data, layout)
