"""The marker picker page (``deftransfer markers``), from plain arrays.

One standalone HTML page that loads ``plotly.min.js`` from its own folder (as
every page of :mod:`deftransfer.viewer` does), so it works offline from
``file://``. It shows the two rest meshes side by side, each in its own 3D scene
with its own camera, and lets the user build the marker list by clicking:

- hovering a mesh shows the vertex under the cursor and rings it. plotly picks
  the front-most triangle under the cursor (its pick pass is depth-tested) and
  reports the corner of that triangle nearest the cursor on screen, as long as
  the mesh is coloured per vertex or uniformly (with per-face colours it reports
  the triangle instead), so the meshes here have one colour each;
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
initial markers are given.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from .errors import MarkerError, MeshError
from .viewer import (
    _DATA_NAMES,
    _GENERATOR,
    _LIGHTING,
    _PLOT_LETTER,
    DIV_ID,
    PLOTLY_JS,
    SOURCE_COLOR,
    TARGET_COLOR,
    _axis,
    _escape,
    _faces,
    _floor_extent,
    _index_pairs,
    _plot_coords,
    _unescape_base64,
    _vertices,
)

__all__ = ["markers_html", "markers_yaml"]

_SOURCE_MARK = "#17407e"
_TARGET_MARK = "#7a2e00"
_SELECTED_MARK = "#e0115f"
_PENDING_MARK = "#10a37f"


def markers_yaml(markers: np.ndarray, *, header: Sequence[str] = ()) -> str:
    """The text the page's Save button writes (the page builds the same text in JS).

    Examples
    --------
    >>> print(markers_yaml(np.array([[3, 7], [12, 40]])), end="")
    markers:
      - "3:7"  # 0
      - "12:40"  # 1
    """
    lines = [f"# {h}" for h in header] + ["markers:"]
    lines += [f'  - "{s}:{t}"  # {k}' for k, (s, t) in enumerate(np.asarray(markers).tolist())]
    return "\n".join(lines) + "\n"


def _mirror(mirror: np.ndarray | None, n: int, name: str) -> list[int] | None:
    if mirror is None:
        return None
    m = np.asarray(mirror)
    if m.shape != (n,) or m.dtype.kind not in "iu" or (n and (m.min() < 0 or m.max() >= n)):
        raise MeshError(f"{name}: expected ({n},) vertex indices, got {m.dtype} {m.shape}")
    return m.tolist()


def _scene(P: np.ndarray, domain: tuple[float, float]) -> tuple[dict, dict]:
    """A scene for one mesh (plot coordinates, z up): equal aspect, a 3/4 side view.

    Returns the scene layout and the light position (far away, on the camera's side).
    """
    lo, hi = P.min(0).astype(np.float64), P.max(0).astype(np.float64)
    box = _floor_extent(hi - lo)
    r = box / np.cbrt(np.prod(box))
    axis = 0 if box[0] >= box[1] else 1  # the longer horizontal axis
    view = 1 - axis
    # Far enough to see the whole mesh in a half-width scene (plotly's 45 degree field).
    dist = 1.7 * max(r[axis], r[2]) + 0.6 * r[view]
    eye = np.zeros(3)
    eye[view], eye[axis], eye[2] = 1.0, 0.35, 0.3
    eye *= dist / np.linalg.norm(eye)
    light = np.zeros(3)
    light[view], light[axis], light[2] = 1.0, 0.5, 1.2
    light *= 1e5 / np.abs(light).max()
    scene = {
        "domain": {"x": list(domain), "y": [0.0, 1.0]},
        "aspectmode": "data",
        "dragmode": "turntable",
        "camera": {"up": {"x": 0, "y": 0, "z": 1}, "center": {"x": 0, "y": 0, "z": 0},
                   "eye": {c: round(float(e), 4) for c, e in zip("xyz", eye, strict=True)},
                   "projection": {"type": "perspective"}},
    }
    for a, c in enumerate("xyz"):
        scene[c + "axis"] = {**_axis(_DATA_NAMES[a]), "showspikes": False}
    return scene, {c: round(float(v), 1) for c, v in zip("xyz", light, strict=True)}


def _hover(label: str, P: np.ndarray) -> str:
    diag = float(np.linalg.norm(np.ptp(P, axis=0)))
    f = f":.{int(np.clip(4 - np.floor(np.log10(max(diag, 1e-12))), 0, 9))}f"
    coords = "<br>".join(f"{name} %{{{_PLOT_LETTER[d]}{f}}}" for d, name in enumerate("xyz"))
    return f"<b>{label}</b> v %{{pointNumber}}<br>{coords}<extra></extra>"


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

    Returns
    -------
    str
        The HTML page; write it beside ``plotly.min.js``
        (:func:`deftransfer.viewer.write_plotly_js`).

    Raises
    ------
    MeshError, MarkerError
        If an array has the wrong shape or an index is out of range.
    """
    import plotly.io as pio

    Vs = _vertices(V_source, "V_source")
    Fs = _faces(F_source, len(Vs), "F_source")
    Vt = _vertices(V_target, "V_target")
    Ft = _faces(F_target, len(Vt), "F_target")
    M = _index_pairs(markers, (len(Vs), len(Vt)), "markers", MarkerError,
                     ("source vertex", "target vertex"))
    mirror = None
    if mirror_source is not None and mirror_target is not None:
        mirror = {"source": _mirror(mirror_source, len(Vs), "mirror_source"),
                  "target": _mirror(mirror_target, len(Vt), "mirror_target")}

    Ps, Pt = _plot_coords(Vs), _plot_coords(Vt)
    scene_s, light_s = _scene(Ps, (0.0, 0.495))
    scene_t, light_t = _scene(Pt, (0.505, 1.0))
    data = []
    for P, F, name, scene, color, light in ((Ps, Fs, "source", "scene", SOURCE_COLOR, light_s),
                                            (Pt, Ft, "target", "scene2", TARGET_COLOR, light_t)):
        data.append({
            "type": "mesh3d", "name": name, "scene": scene,
            "x": np.ascontiguousarray(P[:, 0]), "y": np.ascontiguousarray(P[:, 1]),
            "z": np.ascontiguousarray(P[:, 2]),
            "i": np.ascontiguousarray(F[:, 0]), "j": np.ascontiguousarray(F[:, 1]),
            "k": np.ascontiguousarray(F[:, 2]),
            "color": color, "flatshading": False, "lighting": _LIGHTING,
            "lightposition": light, "hovertemplate": _hover(name, P), "showscale": False,
        })
    for name, scene, color in (("source markers", "scene", _SOURCE_MARK),
                               ("target markers", "scene2", _TARGET_MARK)):
        data.append({
            "type": "scatter3d", "name": name, "scene": scene, "mode": "markers+text",
            "x": [], "y": [], "z": [], "text": [], "hovertext": [],
            "textposition": "top center", "textfont": {"size": 12, "color": color},
            "marker": {"size": 5, "color": color, "line": {"width": 0}},
            "hovertemplate": "<b>%{hovertext}</b><extra></extra>",
        })
    heading = [
        {"text": f"<b>source</b> {_escape(source_name)}: {len(Vs):,} vertices",
         "x": 0.01, "xanchor": "left"},
        {"text": f"<b>target</b> {_escape(target_name)}: {len(Vt):,} vertices",
         "x": 0.515, "xanchor": "left"},
    ]
    layout = {
        "template": "none", "showlegend": False, "uirevision": "keep",
        "margin": {"l": 0, "r": 0, "t": 28, "b": 0},
        "font": {"family": "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif",
                 "size": 13, "color": "#222"},
        "hoverlabel": {"bgcolor": "#ffffff", "font": {"size": 12}},
        "scene": scene_s, "scene2": scene_t,
        "annotations": [{**h, "xref": "paper", "yref": "paper", "y": 1.0, "yanchor": "bottom",
                         "showarrow": False} for h in heading],
    }
    figure = pio.to_json({"data": data, "layout": layout}, validate=False)
    header = [
        "deftransfer markers: 0-based vertex indices, source first",
        f"source: {source_name} ({len(Vs)} vertices)",
        f"target: {target_name} ({len(Vt)} vertices)",
    ]
    payload = {
        "markers": M.tolist(), "mirror": mirror, "n": {"source": len(Vs), "target": len(Vt)},
        "header": "".join(f"# {h}\n" for h in header),
        "config": {"displaylogo": False, "responsive": True, "scrollZoom": True},
        "colors": {"source": _SOURCE_MARK, "target": _TARGET_MARK, "selected": _SELECTED_MARK,
                   "pending": _PENDING_MARK},
    }
    # Inside <script>, "</" must not appear: JSON allows "<" to be written as \u003c.
    script = (f"const FIGURE = {_unescape_base64(figure).replace('<', chr(92) + 'u003c')};\n"
              f"const PICKER = {json.dumps(payload).replace('<', chr(92) + 'u003c')};\n"
              + _SCRIPT)
    mirror_note = ("" if mirror is not None else
                   " title=\"no plane of mirror symmetry found on both meshes\" disabled")
    notes = "".join(f"<div>⚠ {_escape(w)}</div>" for w in warnings)
    return _PAGE.format(
        title=_escape(title), plotly=PLOTLY_JS, div=DIV_ID, script=script, generator=_GENERATOR,
        save_hint=_escape(save_hint), mirror_disabled=mirror_note,
        warnings=f'<div id="warnings">{notes}</div>' if notes else "",
    )


_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
{generator}
<title>{title}</title>
<style>
html,body{{margin:0;height:100%;overflow:hidden;background:#fff;color:#222;
  font:13px/1.4 system-ui,-apple-system,'Segoe UI',Roboto,sans-serif}}
body{{display:flex;flex-direction:column}}
header{{display:flex;flex-wrap:wrap;align-items:center;gap:.5rem 1rem;padding:.45rem .8rem;
  border-bottom:1px solid #e4e6ea}}
header h1{{font-size:1.05rem;font-weight:600;margin:0}}
button{{font:inherit;padding:.2rem .65rem;border:1px solid #c5c9d0;border-radius:4px;
  background:#fff;cursor:pointer}}
button:hover:not(:disabled){{background:#f3f6fb}}
button:disabled{{color:#999;cursor:default}}
button.primary{{border-color:#1f5fb4;background:#1f5fb4;color:#fff}}
button.primary:hover:not(:disabled){{background:#174c91}}
#status{{flex:1 1 20rem;color:#333}}
#status.warn{{color:#b00020}}
main{{flex:1;display:flex;min-height:0}}
#{div}{{flex:1;min-width:0;position:relative}}
aside{{width:13.5rem;border-left:1px solid #e4e6ea;overflow:auto;padding:.4rem .5rem}}
aside h2{{font-size:.9rem;margin:.2rem 0 .4rem;font-weight:600}}
ol{{list-style:none;margin:0;padding:0}}
li{{display:flex;align-items:center;gap:.4rem;padding:.12rem .3rem;border-radius:3px;
  cursor:pointer;font-variant-numeric:tabular-nums}}
li:hover{{background:#f3f6fb}}
li.selected{{background:#fde7ef;outline:1px solid {selected}}}
li .k{{color:#777;min-width:1.6rem;text-align:right}}
li .pair{{flex:1}}
li .dup{{color:#b00020}}
li button{{padding:0 .35rem;line-height:1.2}}
#ring{{position:fixed;width:14px;height:14px;margin:-9px 0 0 -9px;border:2px solid {selected};
  border-radius:50%;pointer-events:none;display:none;box-shadow:0 0 0 1px #fff}}
footer{{padding:.35rem .8rem;border-top:1px solid #e4e6ea;color:#555;font-size:12px}}
footer kbd{{font:11px ui-monospace,monospace;border:1px solid #c5c9d0;border-radius:3px;
  padding:0 .25rem;background:#f7f7f9}}
#hint{{color:#444}}
#warnings{{padding:.3rem .8rem;background:#fff4e5;color:#7a3e00;border-bottom:1px solid #f0d9b5;
  font-size:12px}}
</style>
</head>
<body>
<header>
<h1>{title}</h1>
<span id="status" role="status"></span>
<button id="mirror"{mirror_disabled}>Mirror (M)</button>
<button id="delete" disabled>Delete (Del)</button>
<button id="undo" disabled>Undo (Ctrl+Z)</button>
<button id="save" class="primary" disabled>Save markers.yml (S)</button>
</header>
{warnings}
<main>
<div id="{div}"></div>
<aside><h2 id="count">Pairs</h2><ol id="pairs"></ol></aside>
</main>
<footer>
<div>Click a vertex on one mesh, then its partner on the other, to add a pair ·
click a label or a row to select a pair, then click a vertex to move that end ·
<kbd>Del</kbd> delete · <kbd>M</kbd> mirror the selected pair, <kbd>Shift</kbd>+<kbd>M</kbd>
mirror all · <kbd>Ctrl</kbd>+<kbd>Z</kbd> undo · <kbd>↑</kbd>/<kbd>↓</kbd> select ·
<kbd>Esc</kbd> cancel · <kbd>R</kbd> reset views · <kbd>S</kbd> save ·
drag to rotate, scroll to zoom (each mesh on its own)</div>
<div id="hint">{save_hint}</div>
</footer>
<div id="ring"></div>
<script src="{plotly}"></script>
<script>
if (!window.Plotly) {{
  document.getElementById('status').textContent =
    'This page needs plotly.min.js in its folder; it is written there with the page.';
}} else {{
{script}
}}
</script>
</body>
</html>
""".replace("{selected}", _SELECTED_MARK)

_SCRIPT = r"""
(function () {
  const gd = document.getElementById('deftransfer-plot');
  const SIDES = ['source', 'target'];
  const MESH = {source: 0, target: 1};
  const MARKS = {source: 2, target: 3};
  const SCENE = {source: 'scene', target: 'scene2'};
  const C = PICKER.colors;
  const $ = id => document.getElementById(id);
  let pairs = PICKER.markers.map(p => p.slice());
  let pending = null;      // {side, v}: one end of a new pair
  let selected = -1;       // index of the selected pair
  let hover = null;        // {side, v} (a vertex) or {side, pair} (a label)
  let history = [];
  let saved = JSON.stringify(pairs);
  let pos = null;          // side -> [x, y, z] arrays (plot coordinates)
  let down = null;

  function say(text, warn) {
    const s = $('status');
    s.textContent = text;
    s.className = warn ? 'warn' : '';
  }

  function prompt() {
    if (pending) {
      const other = pending.side === 'source' ? 'target' : 'source';
      say(`${pending.side} v ${pending.v} picked: now click its ${other} vertex (Esc cancels)`);
    } else if (selected >= 0) {
      const [s, t] = pairs[selected];
      say(`pair ${selected} (${s} → ${t}) selected: click a vertex to move that end; ` +
          'Del deletes, M mirrors, Esc deselects');
    } else {
      say(pairs.length ? 'Click a source or target vertex to start a new pair'
                       : 'Click a source vertex, then its target vertex, to add the first pair');
    }
  }

  function remember() {
    history.push(JSON.stringify(pairs));
    if (history.length > 200) history.shift();
  }

  function usedBy(side, v, except) {
    const c = side === 'source' ? 0 : 1;
    return pairs.findIndex((p, k) => k !== except && p[c] === v);
  }

  function duplicateTargets() {
    const count = {};
    pairs.forEach(p => { count[p[1]] = (count[p[1]] || 0) + 1; });
    return count;
  }

  function redraw() {
    const update = {x: [], y: [], z: [], text: [], hovertext: [], 'marker.color': [],
                    'marker.size': []};
    for (const side of SIDES) {
      const c = side === 'source' ? 0 : 1;
      const vs = pairs.map(p => p[c]);
      const text = pairs.map((p, k) => String(k));
      const hov = pairs.map((p, k) => `pair ${k}: source v ${p[0]} → target v ${p[1]}`);
      const col = pairs.map((p, k) => (k === selected ? C.selected : C[side]));
      const size = pairs.map((p, k) => (k === selected ? 8 : 5));
      if (pending && pending.side === side) {
        vs.push(pending.v); text.push('new'); hov.push(`new pair: ${side} v ${pending.v}`);
        col.push(C.pending); size.push(8);
      }
      update.x.push(vs.map(v => pos[side][0][v]));
      update.y.push(vs.map(v => pos[side][1][v]));
      update.z.push(vs.map(v => pos[side][2][v]));
      update.text.push(text); update.hovertext.push(hov);
      update['marker.color'].push(col); update['marker.size'].push(size);
    }
    Plotly.restyle(gd, update, [MARKS.source, MARKS.target]);
    const dup = duplicateTargets();
    const list = $('pairs');
    list.innerHTML = '';
    pairs.forEach((p, k) => {
      const li = document.createElement('li');
      li.dataset.k = k;
      if (k === selected) li.className = 'selected';
      const warn = dup[p[1]] > 1
        ? ` <span class="dup" title="target vertex ${p[1]} is in another pair too">⚠</span>` : '';
      li.innerHTML = `<span class="k">${k}</span>` +
        `<span class="pair">${p[0]} → ${p[1]}${warn}</span>` +
        '<button title="delete this pair">×</button>';
      li.addEventListener('click', ev => {
        if (ev.target.tagName === 'BUTTON') { remove(k); } else { select(k === selected ? -1 : k); }
      });
      list.appendChild(li);
    });
    $('count').textContent = `${pairs.length} pair${pairs.length === 1 ? '' : 's'}`;
    $('save').disabled = pairs.length === 0;
    $('delete').disabled = selected < 0;
    $('undo').disabled = history.length === 0;
    const sel = list.querySelector('li.selected');
    if (sel) sel.scrollIntoView({block: 'nearest'});
    prompt();
  }

  function select(k) {
    selected = k;
    pending = null;
    redraw();
  }

  function remove(k) {
    if (k < 0 || k >= pairs.length) return;
    remember();
    pairs.splice(k, 1);
    selected = -1;
    redraw();
  }

  function add(s, t) {
    const j = usedBy('source', s, -1);
    if (j >= 0) {
      say(`source v ${s} is already in pair ${j} (a source vertex can have one target); ` +
          'select that pair to change it', true);
      return false;
    }
    remember();
    pairs.push([s, t]);
    selected = -1;
    redraw();
    const k = usedBy('target', t, pairs.length - 1);
    if (k >= 0) say(`pair ${pairs.length - 1} added; target v ${t} is in pair ${k} too`, true);
    return true;
  }

  function pick(h) {
    if (h.pair !== undefined) {
      if (h.pair < pairs.length) select(h.pair === selected ? -1 : h.pair);
      return;
    }
    const {side, v} = h;
    if (selected >= 0) {
      const c = side === 'source' ? 0 : 1;
      if (side === 'source' && usedBy('source', v, selected) >= 0) {
        say(`source v ${v} is already in pair ${usedBy('source', v, selected)}`, true);
        return;
      }
      remember();
      pairs[selected][c] = v;
      const k = selected;
      selected = -1;
      redraw();
      say(`pair ${k} is now ${pairs[k][0]} → ${pairs[k][1]}`);
      return;
    }
    if (pending && pending.side !== side) {
      const s = side === 'source' ? v : pending.v;
      const t = side === 'target' ? v : pending.v;
      pending = null;
      if (!add(s, t)) redraw();
      return;
    }
    if (side === 'source' && usedBy('source', v, -1) >= 0) {
      say(`source v ${v} is already in pair ${usedBy('source', v, -1)}; select it to change it`,
          true);
      return;
    }
    pending = {side, v};
    redraw();
  }

  function mirrorOf(k) {
    const [s, t] = pairs[k];
    return [PICKER.mirror.source[s], PICKER.mirror.target[t]];
  }

  function mirror(all) {
    if (!PICKER.mirror) {
      say('no plane of mirror symmetry was found on both meshes', true);
      return;
    }
    if (all) {
      const before = pairs.length;
      const next = pairs.map(p => p.slice());
      for (let k = 0; k < before; ++k) {
        const [ms, mt] = mirrorOf(k);
        if (ms === pairs[k][0] || next.some(p => p[0] === ms)) continue;
        next.push([ms, mt]);
      }
      if (next.length === before) { say('every pair has its mirror image already'); return; }
      remember();
      pairs = next;
      selected = -1;
      redraw();
      say(`${pairs.length - before} mirrored pairs added (${before}–${pairs.length - 1}): ` +
          'check them');
      return;
    }
    const k = selected >= 0 ? selected : pairs.length - 1;
    if (k < 0) { say('add or select a pair to mirror', true); return; }
    const [ms, mt] = mirrorOf(k);
    if (ms === pairs[k][0] && mt === pairs[k][1]) {
      say(`pair ${k} lies on the plane of symmetry: it is its own mirror image`, true);
      return;
    }
    const j = usedBy('source', ms, -1);
    if (j >= 0) {
      say(`the mirror image of pair ${k} is source v ${ms}, already in pair ${j}`, true);
      return;
    }
    remember();
    pairs.push([ms, mt]);
    selected = pairs.length - 1;
    pending = null;
    redraw();
    say(`pair ${selected} (${ms} → ${mt}) is the mirror image of pair ${k}: check it, ` +
        'click a vertex to move an end');
  }

  function undo() {
    if (!history.length) return;
    pairs = JSON.parse(history.pop());
    selected = -1;
    pending = null;
    redraw();
    say('undone');
  }

  function yaml() {
    return PICKER.header + 'markers:\n' +
      pairs.map((p, k) => `  - "${p[0]}:${p[1]}"  # ${k}\n`).join('');
  }

  function save() {
    if (!pairs.length) return;
    const url = URL.createObjectURL(new Blob([yaml()], {type: 'text/yaml'}));
    const a = document.createElement('a');
    a.href = url;
    a.download = 'markers.yml';
    document.body.appendChild(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
    saved = JSON.stringify(pairs);
    say(`saved ${pairs.length} pairs as markers.yml (in your browser's downloads folder)`);
  }

  // The ring around the hovered vertex: projected with the scene's own camera
  // (as plotly places its hover label), so it needs no redraw of the scene.
  function mul(M, p) {
    const o = [0, 0, 0, 0];
    for (let r = 0; r < 4; ++r) {
      o[r] = M[r] * p[0] + M[4 + r] * p[1] + M[8 + r] * p[2] + M[12 + r] * p[3];
    }
    return o;
  }

  function screenOf(side, v) {
    const sc = gd._fullLayout[SCENE[side]]._scene;
    const cam = sc.glplot.cameraParams;
    const s = sc.dataScale;
    let p = [pos[side][0][v] * s[0], pos[side][1][v] * s[1], pos[side][2][v] * s[2], 1];
    p = mul(cam.projection, mul(cam.view, mul(cam.model, p)));
    const r = sc.glplot.canvas.getBoundingClientRect();
    return [r.left + (0.5 + 0.5 * p[0] / p[3]) * r.width,
            r.top + (0.5 - 0.5 * p[1] / p[3]) * r.height];
  }

  function ring(h) {
    const el = $('ring');
    if (!h || h.v === undefined) { el.style.display = 'none'; return; }
    const [x, y] = screenOf(h.side, h.v);
    el.style.left = x + 'px';
    el.style.top = y + 'px';
    el.style.display = 'block';
  }

  function sideOf(curve) {
    for (const side of SIDES) {
      if (curve === MESH[side]) return [side, 'mesh'];
      if (curve === MARKS[side]) return [side, 'marks'];
    }
    return [null, null];
  }

  Plotly.newPlot(gd, FIGURE.data, FIGURE.layout, PICKER.config).then(() => {
    pos = {};
    for (const side of SIDES) {
      const t = gd._fullData[MESH[side]];
      pos[side] = [t.x, t.y, t.z];
    }
    const cameras = {scene: gd.layout.scene.camera, scene2: gd.layout.scene2.camera};
    const initial = JSON.parse(JSON.stringify(cameras));

    gd.on('plotly_hover', ev => {
      const p = ev.points[0];
      const [side, kind] = sideOf(p.curveNumber);
      if (!side) return;
      if (kind === 'mesh') hover = {side, v: p.pointNumber};
      else if (p.pointNumber < pairs.length) hover = {side, pair: p.pointNumber};
      else hover = null;
      ring(hover);
    });
    gd.on('plotly_unhover', () => { hover = null; ring(null); });
    gd.on('plotly_relayouting', () => ring(null));
    gd.addEventListener('pointerdown', ev => {
      down = ev.button === 0 ? [ev.clientX, ev.clientY, hover] : null;
    }, true);
    gd.addEventListener('pointerup', ev => {
      if (!down) return;
      const moved = Math.hypot(ev.clientX - down[0], ev.clientY - down[1]);
      const h = hover || down[2];
      down = null;
      if (moved < 5 && h) pick(h);
    }, true);

    $('save').addEventListener('click', save);
    $('undo').addEventListener('click', undo);
    $('delete').addEventListener('click', () => remove(selected));
    $('mirror').addEventListener('click', ev => mirror(ev.shiftKey));
    document.addEventListener('keydown', ev => {
      if (ev.target.tagName === 'INPUT' || ev.target.tagName === 'TEXTAREA') return;
      const key = ev.key;
      const mod = ev.ctrlKey || ev.metaKey;
      if (mod && (key === 'z' || key === 'Z')) { undo(); ev.preventDefault(); }
      else if (mod && (key === 's' || key === 'S')) { save(); ev.preventDefault(); }
      else if (mod || ev.altKey) return;
      else if (key === 'Escape') { pending = null; selected = -1; redraw(); }
      else if (key === 'Delete' || key === 'Backspace') { remove(selected); ev.preventDefault(); }
      else if (key === 'm' || key === 'M') mirror(ev.shiftKey);
      else if (key === 's' || key === 'S') save();
      else if (key === 'ArrowDown' || key === 'ArrowUp') {
        if (!pairs.length) return;
        const step = key === 'ArrowDown' ? 1 : -1;
        select(selected < 0 ? (step > 0 ? 0 : pairs.length - 1)
                            : (selected + step + pairs.length) % pairs.length);
        ev.preventDefault();
      } else if (key === 'r' || key === 'R') {
        Plotly.relayout(gd, {'scene.camera': initial.scene, 'scene2.camera': initial.scene2});
      }
    });
    window.addEventListener('beforeunload', ev => {
      if (JSON.stringify(pairs) !== saved) { ev.preventDefault(); ev.returnValue = ''; }
    });
    redraw();
    gd.dataset.ready = '1';
  });
})();
"""
