"""The preview pages of a transfer, from plain arrays: pose, animation, blendshapes (the
correspondence's page: :mod:`.correspondence_page`).

Each function returns one standalone HTML page (write it beside ``plotly.min.js``,
:func:`deftransfer.web.write_plotly_js`). The module computes nothing but what
display needs: colours from given positions, a side-by-side offset, axis ranges
(:mod:`.figures`); :mod:`.templates` wraps the figure in the page template.

Labels
------
Markers are labelled ``k: s→t`` (marker index, source vertex, target vertex), or
only ``k`` when there are more than 30 of them, with the full label on hover. In
the animation, whose frames carry positions only, the source's hover label says by
how much it is drawn shifted instead of giving its true position.

Frames
------
A target exported in another frame (a Z-up file) is drawn turned back by ``frame``
(the rotation of the rest-pose similarity), so it is seen from the source's front;
hovering still gives its file's coordinates (from ``customdata``).

Size
----
For a 22k-vertex target and an 8.4k-vertex source a pose page is about 1.0 MB, the
correspondence page 1.9 MB and a 10-pose animation 5.9 MB (frames carry positions
only); with plotly.min.js (4.8 MB) a whole job's pages stay under 25 MB and take
about a second to make.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from html import escape

import numpy as np

from ..errors import PoseError
from . import figures as fg
from .site import relative_link
from .templates import DIV_ID, figure_dict, figure_page, fill, plot_page

__all__ = ["animation_html", "blendshapes_html", "pose_html"]

#: Time each pose is shown when playing, when the poses have no frame rate of their own.
FRAME_MS = 700
#: The frame-rate box accepts up to this many poses per second.
MAX_FPS = 120


# --------------------------------------------------------------------------------------
# Pose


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
        The pose page; write it beside ``plotly.min.js``.

    Raises
    ------
    MeshError, MarkerError
        If an array has the wrong shape, or a triangle or marker names a missing vertex.
    """
    Vs, Fs, Vt, Ft = fg.page_pair(V_source=V_source, F_source=F_source, V_target=V_target,
                                  F_target=F_target)
    R = fg.frame_rotation(frame)
    Ps, Pt = fg.plot_coords(Vs), fg.plot_coords(fg.turned(Vt, R))
    side = fg.Side([Ps], [Pt])
    light = side.light()
    data = [
        fg.mesh_trace(side.shifted(Ps), Fs, name="source", color=fg.SOURCE_COLOR, light=light,
                      customdata=Ps[:, side.axis],
                      hovertemplate=side.hover("source", true_axis=True)),
        fg.mesh_trace(Pt, Ft, name="target", color=fg.TARGET_COLOR, light=light,
                      customdata=None if R is None else Vt,
                      hovertemplate=side.hover("target", true_all=R is not None)),
    ]
    subtitle = (f"source (left) {len(Vs):,} vertices, {fg.count(len(Fs), 'triangle')}; "
                f"target (right) {len(Vt):,} vertices, {fg.count(len(Ft), 'triangle')}")
    if markers is not None:
        markers = fg.page_markers(markers, len(Vs), len(Vt))
        labels = fg.marker_labels(markers)
        Ms = Ps[markers[:, 0]]
        data += [
            fg.marker_trace(side.shifted(Ms), labels, name="source markers",
                            color=fg.SOURCE_MARKER_COLOR, side=side, true_axis=Ms[:, side.axis]),
            fg.marker_trace(Pt[markers[:, 1]], labels, name="target markers",
                            color=fg.TARGET_MARKER_COLOR, side=side,
                            true_all=None if R is None else Vt[markers[:, 1]]),
        ]
        subtitle += f"; {fg.count(len(markers), 'marker')}"
    return figure_page("pose", title, data, fg.layout(title, subtitle, fg.scene(side)))


# --------------------------------------------------------------------------------------
# Animation


def animation_html(
    *,
    F_source: np.ndarray,
    F_target: np.ndarray,
    source_frames: np.ndarray,
    target_frames: np.ndarray,
    names: Sequence[str],
    title: str = "Animation",
    frame_ms: float = FRAME_MS,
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
    frame_ms : float
        Time each pose is shown when playing, in milliseconds, when ``fps`` is not given.
    fps : float, optional
        The poses' own frame rate (an animation's), when known: the page plays at it.
    frame : (3, 3) float array, optional
        The rotation of the rest-pose similarity (source -> target frame): the
        target is drawn turned back by it, so it is seen from the source's front
        (its hover then gives positions in the source's frame, and says so).

    Notes
    -----
    Above the plot, a frame-rate box sets the playing speed (it starts at ``fps``,
    or at ``1000 / frame_ms``) and a "loop" box (on) starts again from the first
    pose at the end.

    Returns
    -------
    str
        The animation page; write it beside ``plotly.min.js``.

    Raises
    ------
    PoseError
        If the frame stacks or names do not agree in count or vertex count.
    MeshError
        If a face array is malformed.
    """
    if fps is not None:
        if not 0 < fps <= MAX_FPS:
            raise PoseError(f"fps: expected a frame rate above 0 and up to {MAX_FPS}, got {fps}")
        frame_ms = 1000.0 / fps
    S, T, names = _animation_input(source_frames, target_frames, names)
    Fs = fg.page_faces(F_source, S.shape[1], "F_source")
    Ft = fg.page_faces(F_target, T.shape[1], "F_target")
    R = fg.frame_rotation(frame)
    S, T = fg.plot_coords(S), fg.plot_coords(fg.turned(T, R))
    side = fg.Side([S], [T])
    S = side.shifted(S)
    lo, hi = fg.extent(S, T)
    # Pad every axis by a little of the largest extent (also gives a flat axis a range).
    pad = 0.03 * max(float(np.max(hi - lo)), 1e-12)
    light = side.light()
    shift = f"{side.shift:+.{side.decimals}f}"
    note = f"<br><i>drawn shifted by {shift} in {'xyz'[side.data_axis]}</i>"
    data = [
        fg.mesh_trace(S[0], Fs, name="source", color=fg.SOURCE_COLOR, light=light,
                      hovertemplate=side.hover("source", note=note)),
        fg.mesh_trace(T[0], Ft, name="target", color=fg.TARGET_COLOR, light=light,
                      hovertemplate=side.hover("target", note="" if R is None else
                                               "<br><i>drawn turned into the source's frame</i>")),
    ]
    subtitle = (f"{fg.count(len(names), 'pose')}; source (left) {S.shape[1]:,} vertices, "
                f"target (right) {T.shape[1]:,} vertices"
                + (f"; {fps:g} fps, the poses' own rate" if fps is not None else ""))
    # Play/pause and the slider sit in the bottom margin, below the scene.
    layout = fg.layout(title, subtitle, fg.scene(side, (lo - pad, hi + pad)), bottom=84)
    layout.update(_play_controls(names, frame_ms))
    rate = f"{1000.0 / frame_ms:.3g}"
    return plot_page(
        title=title, kind="animation",
        body=fill("animation.html", div=DIV_ID, fps=rate, max_fps=MAX_FPS),
        figure=figure_dict(data, layout, _animation_frames(names, S, T)),
        styles=["page.css"], scripts=["animation.js"],
        data={"animation": {"names": names, "fps": float(rate), "max_fps": MAX_FPS}},
    )


def _animation_input(source_frames, target_frames, names) -> tuple[np.ndarray, np.ndarray,
                                                                   list[str]]:
    """The frame stacks as float32 ``(P, n, 3)`` and the names made unique, or a PoseError."""
    S = np.asarray(source_frames)
    T = np.asarray(target_frames)
    names = [str(n) for n in names]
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
    S = fg.page_vertices(S.reshape(-1, 3), "source_frames").reshape(S.shape)
    T = fg.page_vertices(T.reshape(-1, 3), "target_frames").reshape(T.shape)
    return S, T, _unique(names)


def _animation_frames(names: list[str], S: np.ndarray, T: np.ndarray) -> list[dict]:
    """One plotly frame per pose, with the positions of both meshes only."""
    def positions(P: np.ndarray) -> dict:
        return {"type": "mesh3d", "x": np.ascontiguousarray(P[:, 0]),
                "y": np.ascontiguousarray(P[:, 1]), "z": np.ascontiguousarray(P[:, 2])}

    return [{"name": name, "traces": [0, 1], "data": [positions(Sp), positions(Tp)]}
            for name, Sp, Tp in zip(names, S, T, strict=True)]


def _play_controls(names: list[str], frame_ms: float) -> dict:
    """plotly's Play/Pause buttons and the pose slider (layout ``updatemenus``, ``sliders``)."""
    still = {"mode": "immediate", "frame": {"duration": 0, "redraw": True},
             "transition": {"duration": 0}}
    return {
        "updatemenus": [{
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
        }],
        "sliders": [{
            "active": 0,
            "x": 0.2, "xanchor": "left", "len": 0.78, "y": 0.0, "yanchor": "top",
            "pad": {"t": 6, "b": 0},
            "currentvalue": {"prefix": "pose: ", "visible": True, "xanchor": "left"},
            "transition": {"duration": 0},
            "steps": [{"label": escape(name), "method": "animate", "args": [[name], still]}
                      for name in names],
        }],
    }


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for name in names:
        k = seen.get(name, 0)
        seen[name] = k + 1
        out.append(name if k == 0 else f"{name} #{k + 1}")
    return out


# --------------------------------------------------------------------------------------
# Blendshapes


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
        The blendshapes page; write it beside ``plotly.min.js``.

    Raises
    ------
    PoseError
        If the shapes and names do not agree in count or vertex count.
    MeshError
        If an array is malformed.
    ValueError
        If a link is not a relative file path.
    """
    V = fg.page_vertices(V_target, "V_target")
    F = fg.page_faces(F_target, len(V), "F_target")
    S = np.asarray(shapes)
    names = [str(n) for n in names]
    if S.ndim != 3 or S.shape[1:] != V.shape or len(S) != len(names) or not len(S):
        raise PoseError(f"shapes: expected a (P, {len(V)}, 3) array and P names (P >= 1), "
                        f"got shape {S.shape} and {len(names)} names")
    S = fg.page_vertices(S.reshape(-1, 3), "shapes").reshape(S.shape)
    R = fg.frame_rotation(frame)
    P0 = fg.plot_coords(fg.turned(V, R)).astype(np.float32)
    D = (fg.plot_coords(fg.turned(S, R)).astype(np.float32) - P0[None]).astype("<f4")
    side = fg.Side([P0], [P0])
    lo, hi = fg.extent(P0, *(P0 + D))
    pad = 0.03 * max(float(np.max(hi - lo)), 1e-12)
    data = [fg.mesh_trace(P0, F, name="target", color=fg.TARGET_COLOR, light=side.light(),
                          customdata=None if R is None else V,
                          hovertemplate=side.hover("target", true_all=R is not None,
                                                   note="" if R is None else "<br><i>neutral</i>"))]
    layout = fg.layout(title, f"{fg.count(len(names), 'shape')}; {len(V):,} vertices, "
                       f"{fg.count(len(F), 'triangle')}", fg.scene(side, (lo - pad, hi + pad)))
    shapes_data = {
        "n": len(V),
        "names": names,
        # plotly's typed-array form, which the page decodes itself
        "base": {"dtype": "f4", "bdata": base64.b64encode(P0.astype("<f4").tobytes()).decode()},
        "delta": {"dtype": "f4", "bdata": base64.b64encode(D.tobytes()).decode()},
        "paragraphs": [p.strip() for p in summary.split("\n\n") if p.strip()],
        "links": [[label, relative_link(href)] for label, href in links],
    }
    return plot_page(title=title, kind="blendshapes", body=fill("blendshapes.html", div=DIV_ID),
                     figure=figure_dict(data, layout), styles=["page.css"],
                     scripts=["blendshapes.js"], data={"shapes": shapes_data})
