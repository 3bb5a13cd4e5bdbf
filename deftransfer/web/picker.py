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
  a pair is selected by a click on its label or its row, and then a click on a
  vertex moves that end of it; Delete removes it; Ctrl+Z undoes;
- with a plane of mirror symmetry on both meshes (computed by the caller, see
  :func:`deftransfer.symmetry.mirror_symmetry`), M adds the mirror image of the
  selected pair and Shift+M of every pair that has none yet;
- "Save" downloads ``markers.yml`` (0-based indices, source first, the format
  :func:`deftransfer.io.read_markers` reads); the page says where to put it.

The page computes nothing but the display: positions, mirror maps and the
initial markers are given. Its behaviour is ``static/picker.js`` (which also says
how it keeps up on software WebGL), its layout ``static/picker.html`` and
``picker.css``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import MeshError
from . import figures as fg
from .templates import DIV_ID, Markup, figure_dict, fill, fill_each, plot_page

__all__ = ["markers_html"]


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
) -> str:
    """The marker picker page for a source and a target rest mesh.

    Parameters
    ----------
    V_source : (n_s, 3) float array
    F_source : (m_s, 3) int array
    V_target : (n_t, 3) float array
    F_target : (m_t, 3) int array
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

    Returns
    -------
    str
        The HTML page; write it beside ``plotly.min.js``
        (:func:`deftransfer.web.write_plotly_js`).

    Raises
    ------
    MeshError, MarkerError
        If an array has the wrong shape or an index is out of range.
    """
    Vs = fg.page_vertices(V_source, "V_source")
    Fs = fg.page_faces(F_source, len(Vs), "F_source")
    Vt = fg.page_vertices(V_target, "V_target")
    Ft = fg.page_faces(F_target, len(Vt), "F_target")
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
    picker = {
        "markers": M.tolist(), "mirror": mirror, "n": {"source": len(Vs), "target": len(Vt)},
        "header": "".join(f"# {h}\n" for h in header),
        "colors": {"source": fg.SOURCE_MARKER_COLOR, "target": fg.TARGET_MARKER_COLOR,
                   "selected": fg.SELECTED_MARKER_COLOR, "pending": fg.PENDING_MARKER_COLOR},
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
        data.append({
            "type": "scatter3d", "name": name, "scene": scene, "mode": "markers+text",
            "x": [], "y": [], "z": [], "text": [], "hovertext": [],
            "textposition": "top center",
            # (gl text of size 12 came out 5-8 px tall: too small to read on a small mesh)
            "textfont": {"size": 14, "weight": "bold", "color": color},
            # (plotly's default opacity for points of several sizes is 0.7, which sends
            # the whole scene through its transparency pass: a second full draw)
            "marker": {"size": 5, "color": color, "opacity": 1.0, "line": {"width": 0}},
            "hovertemplate": "<b>%{hovertext}</b><extra></extra>",
        })
    layout = {
        "template": "none", "showlegend": False, "uirevision": "keep",
        "margin": {"l": 0, "r": 0, "t": 0, "b": 0},
        "font": {"family": fg.FONT, "size": 13, "color": "#222"},
        "hoverlabel": {"bgcolor": "#ffffff", "font": {"size": 12}},
        "scene": scene_s, "scene2": scene_t,
    }
    return figure_dict(data, layout)
