"""The correspondence's page, from plain arrays: the target beside the source as the
correspondence deformed it, coloured so that matching regions share a colour
(:mod:`.pair_colors`), with an overlay and the fit's heat map (see
:mod:`.pages` for the labels, frames and sizes all pages share)."""

from __future__ import annotations

from collections.abc import Sequence
from html import escape

import numpy as np

from ..errors import CorrespondenceError, MeshError
from ..validate import checked_index_pairs
from . import figures as fg
from .pair_colors import correspondence_vertex_colors, unmatched_triangles
from .templates import figure_page

__all__ = ["correspondence_html"]


def correspondence_html(
    *,
    V_source_deformed: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    pairs: np.ndarray,
    markers: np.ndarray,
    title: str = "Correspondence",
    unmatched_color: str = fg.UNMATCHED_COLOR,
    similarity: str = "",
    target_distance: np.ndarray | None = None,
    worst_markers: Sequence[tuple[int, int, int, float]] | None = None,
    frame: np.ndarray | None = None,
    part_map: Sequence[str] = (),
) -> str:
    """A page showing the triangle correspondence between source and target.

    The target and the source as deformed by the last correspondence iteration
    (already in the target's shape) are shown side by side; a button switches to
    an overlay, with the deformed source drawn as a translucent shell over the
    target. Triangles are coloured by
    :func:`~deftransfer.web.pair_colors.correspondence_colors`, so
    corresponding regions share a colour; target triangles with no pair are drawn in
    ``unmatched_color`` and counted in a note. Markers are labelled points
    ``"k: s→t"`` on both meshes.

    Parameters
    ----------
    V_source_deformed : (n_s, 3) float array
        The source as the last correspondence iteration deformed it.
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
    part_map : sequence of str
        The part map of meshes of several pieces, a line per source part
        (:meth:`deftransfer.pieces.PieceMap.by_name`), listed at the scene's top left.

    Returns
    -------
    str
        The correspondence page; write it beside ``plotly.min.js``.

    Raises
    ------
    MeshError, CorrespondenceError, MarkerError
        If an array has the wrong shape or an index is out of range.

    Notes
    -----
    The meshes are coloured per vertex
    (:func:`~deftransfer.web.pair_colors.correspondence_vertex_colors`), so
    hovering shows the vertex under the cursor, not a triangle number.
    """
    Vs, Fs, Vt, Ft = fg.page_pair(V_source=V_source_deformed, F_source=F_source, V_target=V_target,
                                  F_target=F_target, source="V_source_deformed")
    pairs = checked_index_pairs(pairs, (len(Fs), len(Ft)), "pairs", CorrespondenceError,
                                ("source triangle", "target triangle"))
    markers = fg.page_markers(markers, len(Vs), len(Vt))
    R = fg.frame_rotation(frame)
    Ps, Pt = fg.plot_coords(fg.turned(Vs, R)), fg.plot_coords(fg.turned(Vt, R))
    side = fg.Side([Ps], [Pt])
    data = _correspondence_traces(Vs, Fs, Vt, Ft, Ps, Pt, side, pairs, markers,
                                  unmatched_color, turned=R is not None)
    # Side by side (the initial state), overlay: which traces each button shows.
    views = [("Side by side", [True, True, True, True, False, False]),
             ("Overlay", [True, True, False, False, True, True])]
    if target_distance is not None:
        data.append(_fit_distance_trace(target_distance, Vt, Pt, Ft, side, turned=R is not None))
        views = [(label, [*shown, False]) for label, shown in views]
        views.append(("Fit distance", [False, True, True, True, False, False, True]))
    unmatched = unmatched_triangles(pairs, len(Ft))
    subtitle = (
        f"source {len(Vs):,} vertices, "
        f"{fg.count(len(Fs), 'triangle')}; target {len(Vt):,} vertices, "
        f"{fg.count(len(Ft), 'triangle')}; {fg.count(len(pairs), 'triangle pair')}, "
        f"{fg.count(len(markers), 'marker')}"
        + (f"; target = source × {escape(similarity)}" if similarity else "")
    )
    # Buttons and the note sit in the bottom margin, below the scene.
    layout = fg.layout(title, subtitle, fg.scene(side), bottom=80 if worst_markers else 64)
    layout["updatemenus"] = [_view_buttons(views)]
    layout["annotations"] = [_correspondence_note(unmatched, len(markers), unmatched_color,
                                                  worst_markers)]
    if part_map:
        layout["annotations"].append(_part_map_note(part_map))
    return figure_page("correspondence", title, data, layout)


def _correspondence_traces(Vs, Fs, Vt, Ft, Ps, Pt, side: fg.Side, pairs, markers,
                           unmatched_color: str, *, turned: bool) -> list[dict]:
    """Target, its markers, the deformed source beside it and its markers, then the
    overlay copies of the source (hidden): six traces, coloured per vertex."""
    src_colors, tgt_colors = correspondence_vertex_colors(
        V_source_deformed=Vs, F_source=Fs, n_target=len(Vt), F_target=Ft, pairs=pairs,
        unmatched_color=unmatched_color,
    )
    light = side.light()
    labels = fg.marker_labels(markers)
    Ms, Mt = Ps[markers[:, 0]], Pt[markers[:, 1]]
    # Hover shows true positions: of the shifted axis, or all three when drawn turned.
    true_s, true_ms = (Vs, Vs[markers[:, 0]]) if turned else (Ps[:, side.axis],
                                                              Ms[:, side.axis])
    return [
        fg.mesh_trace(Pt, Ft, name="target", vertexcolor=tgt_colors, light=light,
                      customdata=Vt if turned else None,
                      hovertemplate=side.hover("target", true_all=turned)),
        fg.marker_trace(Mt, labels, name="target markers", color=fg.TARGET_MARKER_COLOR,
                        side=side, true_all=Vt[markers[:, 1]] if turned else None),
        fg.mesh_trace(side.shifted(Ps), Fs, name="deformed source", vertexcolor=src_colors,
                      light=light, customdata=true_s,
                      hovertemplate=side.hover("deformed source", true_axis=True,
                                               true_all=turned)),
        fg.marker_trace(side.shifted(Ms), labels, name="source markers",
                        color=fg.SOURCE_MARKER_COLOR, side=side,
                        true_axis=None if turned else true_ms,
                        true_all=true_ms if turned else None),
        fg.mesh_trace(Ps, Fs, name="deformed source (overlay)", color=fg.OVERLAY_COLOR,
                      opacity=0.35, light=light, customdata=Vs if turned else None,
                      hovertemplate=side.hover("deformed source", true_all=turned),
                      visible=False),
        fg.marker_trace(Ms, labels, name="source markers (overlay)",
                        color=fg.SOURCE_MARKER_COLOR, side=side,
                        true_all=true_ms if turned else None, visible=False),
    ]


def _fit_distance_trace(target_distance, Vt, Pt, Ft, side: fg.Side, *, turned: bool) -> dict:
    """The target as a heat map of its distance to the deformed source (hidden)."""
    d = np.asarray(target_distance, np.float64).reshape(-1)
    if d.shape != (len(Vt),) or not np.isfinite(d).all():
        raise MeshError(f"target_distance: expected {len(Vt)} finite distances, got {d.shape}")
    percent = (100.0 * d).astype(np.float32)
    top = float(max(np.percentile(percent, 99), 1.5))
    return fg.mesh_trace(
        Pt, Ft, name="target (fit distance)", light=side.light(), visible=False,
        customdata=np.column_stack([Vt, percent]) if turned else percent,
        hovertemplate=side.hover("target", true_all=turned, note="<br>fit distance %{customdata"
                                 + ("[3]" if turned else "") + ":.2f} %"),
        intensity={
            "intensity": percent, "cmin": 0.0, "cmax": round(top, 2),
            "colorscale": "YlOrRd",
            "colorbar": {"title": {"text": "distance to the<br>deformed source<br>"
                                   "(% of target size)"},
                         "len": 0.6, "thickness": 14, "x": 0.99, "xanchor": "right"},
        })


def _correspondence_note(unmatched: np.ndarray, n_markers: int, unmatched_color: str,
                         worst_markers: Sequence[tuple[int, int, int, float]] | None) -> dict:
    """The annotation under the scene: unpaired triangles, what the colours mean, markers."""
    n_un, m_t = int(unmatched.sum()), len(unmatched)
    worst = ""
    if worst_markers:
        worst = ("<br>worst rest-pose fit (% of target size): "
                 + ", ".join(f"{k}: {s}→{t} {100 * r:.1f} %" for k, s, t, r in worst_markers))
    return {
        "xref": "paper", "yref": "paper", "x": 0.99, "y": 0.0,
        "xanchor": "right", "yanchor": "top", "align": "right", "showarrow": False,
        "bgcolor": "rgba(255,255,255,0.85)",
        "text": (
            f"<span style='color:{unmatched_color}'>■</span> target triangles with no pair: "
            f"{n_un:,} of {m_t:,} ({100.0 * n_un / m_t:.1f}%)<br>"
            "colour = position on the deformed source; a target triangle takes the mean "
            "colour of its source partners<br>"
            + ("markers: k: source vertex → target vertex" if n_markers <= fg.FULL_MARKER_LABELS
               else "markers: k (hover one for k: source vertex → target vertex)")
            + worst
        ),
    }


def _view_buttons(views: list[tuple[str, list[bool]]]) -> dict:
    """A row of buttons, one per view: its label and which traces it shows."""
    return {
        "type": "buttons",
        "direction": "right",
        "active": 0,
        "x": 0.01, "xanchor": "left", "y": 0.0, "yanchor": "top",
        "pad": {"t": 14},
        "bgcolor": "#ffffff",
        "buttons": [{"label": label, "method": "restyle", "args": [{"visible": shown}]}
                    for label, shown in views],
    }


def _part_map_note(part_map: Sequence[str]) -> dict:
    """The part map, a line per source part, at the scene's top left."""
    return {
        "xref": "paper", "yref": "paper", "x": 0.0, "y": 1.0, "xanchor": "left",
        "yanchor": "top", "align": "left", "showarrow": False, "font": {"size": 11},
        "bgcolor": "rgba(255,255,255,0.85)",
        "text": "part map (source → target)<br>" + "<br>".join(
            escape(line.replace(" -> ", " → ")) for line in part_map),
    }
