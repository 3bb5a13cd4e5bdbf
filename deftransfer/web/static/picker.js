// The marker picker (deftransfer markers): click pairs of vertices on two meshes.
//
// PAGE.picker: {markers (the pairs to start from), mirror ({source, target}: the
// vertex each vertex mirrors to, or null), n (vertex counts), header (of the saved
// file), colors}. Traces: 0, 1 the source and target meshes (in scenes 'scene' and
// 'scene2'), 2, 3 their marker points.
//
// Keeping up on software WebGL (SwiftShader, headless and remote machines), where one
// draw of a 44k-triangle scene takes a few hundred milliseconds:
// - the page picks vertices and marker labels itself, from the scenes' cameras (the
//   front-most triangle under the cursor and its corner nearest the cursor, as plotly's
//   pick buffer gives them), so hovering draws no WebGL at all; plotly's own picking,
//   which draws the hovered scene again on every mouse move, is switched off;
// - a click restyles only the marker traces that changed, and plotly is kept from
//   uploading the untouched traces again and from drawing the untouched scene (see
//   `restyle`);
// - the scenes are drawn at the screen's resolution (not plotly's 2x), and the marker
//   points are opaque (so no scene needs plotly's transparency pass).
'use strict';

(function () {
  const $ = id => document.getElementById(id);
  if (PAGE.picker.mirror) $('mirror').disabled = false;
  else $('mirror').title = 'no plane of mirror symmetry found on both meshes';
  // The scenes at the screen's resolution: plotly draws 3D scenes at twice the CSS
  // pixels by default, four times the pixels to shade on a standard screen (the
  // canvases keep WebGL's antialiasing).
  PAGE.config.plotGlPixelRatio = Math.min(2, Math.max(1, window.devicePixelRatio || 1));
})();

whenPlotted.push(gd => {
  const PICKER = PAGE.picker;
  const SIDES = ['source', 'target'];
  const MESH = {source: 0, target: 1};
  const MARKS = {source: 2, target: 3};
  const SCENE = {source: 'scene', target: 'scene2'};
  const C = PICKER.colors;
  const $ = id => document.getElementById(id);
  let pairs = PICKER.markers.map(p => p.slice());
  let pending = null;      // {side, v}: one end of a new pair
  let selected = -1;       // index of the selected pair
  let hover = null;        // {side, v} (a vertex) or {side, pair, v} (a marker label)
  let history = [];
  let saved = JSON.stringify(pairs);
  let down = null;         // where the left button went down: [x, y]
  let mouse = null;        // the last mouse position: [x, y]

  // ------------------------------------------------------------------------------------
  // The status line and the list

  function say(text, warn) {
    const s = $('status');
    s.textContent = text;
    s.title = text;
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

  function plural(n, what) {
    return `${n} ${what}${n === 1 ? '' : 's'}`;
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

  function list() {
    const dup = duplicateTargets();
    const ol = $('pairs');
    ol.innerHTML = '';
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
      ol.appendChild(li);
    });
    $('count').textContent = plural(pairs.length, 'pair');
    $('save').disabled = pairs.length === 0;
    $('delete').disabled = selected < 0;
    $('undo').disabled = history.length === 0;
    const sel = ol.querySelector('li.selected');
    if (sel) sel.scrollIntoView({block: 'nearest'});
  }

  // ------------------------------------------------------------------------------------
  // The marker traces

  // Plotly.restyle plots every 3D scene again: gl3d's scene.plot calls update() on each
  // of the scene's trace objects (a mesh's rebuilds its WebGL buffers and normals) and
  // then draws the scene, so a click used to upload and draw both meshes again. Only
  // the marker traces ever change here: while they are restyled, the trace objects of
  // the other traces keep what they have, and a scene none of whose traces is restyled
  // is not drawn. (The page's picking replaces plotly's, so no pick buffer is drawn.)
  let restyling = null;  // the indices of the traces being restyled
  const noop = () => {};

  function guard() {
    for (const side of SIDES) {
      const sc = gd._fullLayout[SCENE[side]]._scene;
      const glplot = sc.glplot;
      glplot.mouseListener.enabled = false;
      if (!glplot.dtGuarded) {
        const redraw = glplot.redraw;
        glplot.redraw = function () {
          if (restyling && !restyling.has(MARKS[side]) && !restyling.has(MESH[side])) return;
          return redraw.apply(this, arguments);
        };
        glplot.dtGuarded = true;
      }
      for (const obj of Object.values(sc.traces)) {
        if (obj.dtGuarded) continue;
        const update = obj.update;
        obj.update = function (data) {
          if (restyling && !restyling.has(data.index)) { this.data = data; return undefined; }
          return update.apply(this, arguments);
        };
        obj.dtGuarded = true;
      }
      for (const obj of glplot.objects) obj.drawPick = noop;
    }
  }

  function restyle(update, indices) {
    const mine = restyling = new Set(indices);
    const done = () => { if (restyling === mine) restyling = null; };
    Plotly.restyle(gd, update, indices).then(done, done);
    guard();  // a marker trace's first points make new trace objects
  }

  const none = JSON.stringify([[], [], [], [], []]);
  const drawn = {source: none, target: none};  // what each marker trace shows

  function markers() {
    const changed = [];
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
      const key = JSON.stringify([vs, text, hov, col, size]);
      if (key === drawn[side]) continue;
      drawn[side] = key;
      changed.push(MARKS[side]);
      const P = positions[side];
      update.x.push(vs.map(v => P.x[v]));
      update.y.push(vs.map(v => P.y[v]));
      update.z.push(vs.map(v => P.z[v]));
      update.text.push(text); update.hovertext.push(hov);
      update['marker.color'].push(col); update['marker.size'].push(size);
    }
    if (changed.length) restyle(update, changed);
  }

  // Show the pairs (and the pending end); `message` replaces the prompt.
  function redraw(message) {
    markers();
    list();
    if (message) say(message, true);
    else prompt();
    if (hover) hover = hit(hover.side, mouse);
    label(hover, true);
  }

  // ------------------------------------------------------------------------------------
  // Editing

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

  // Add the pair (s, t); false (and a message) if s is in a pair already.
  function add(s, t) {
    const j = usedBy('source', s, -1);
    if (j >= 0) {
      redraw(`source v ${s} is already in pair ${j} (a source vertex can have one target); ` +
             'select that pair to change it');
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

  // A click on `h`: a vertex {side, v}, or a marker label {side, pair, v}.
  function pick(h) {
    // With one end of a new pair picked, a click on the other mesh completes the pair,
    // also on a vertex that is in a pair already (its label is under the cursor): a
    // target vertex may be in several pairs (the list flags it).
    if (pending && pending.side !== h.side) {
      const s = h.side === 'source' ? h.v : pending.v;
      const t = h.side === 'target' ? h.v : pending.v;
      pending = null;
      add(s, t);
      return;
    }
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
      const added = pairs.length - before;
      say(`${plural(added, 'mirrored pair')} added (` +
          (added === 1 ? `${before}` : `${before}–${pairs.length - 1}`) + '): check them');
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
    say(`saved ${plural(pairs.length, 'pair')} as markers.yml (in your browser's downloads ` +
        'folder)');
  }

  // ------------------------------------------------------------------------------------
  // Picking: what is under the cursor, from the scene's camera

  // Plot positions and triangles of each mesh, as plotly holds them.
  const positions = {}, triangles = {};
  for (const side of SIDES) {
    const t = gd._fullData[MESH[side]];
    positions[side] = {x: t.x, y: t.y, z: t.z};
    triangles[side] = {i: t.i, j: t.j, k: t.k};
  }

  // Each mesh's vertices on screen (X, Y in client pixels, 1/w for depth), kept until
  // the camera or the scene's place changes.
  const projected = {};

  function projection(side) {
    const sc = gd._fullLayout[SCENE[side]]._scene;
    const cam = sc.glplot.cameraParams, s = sc.dataScale;
    const r = sc.glplot.canvas.getBoundingClientRect();
    const key = [...cam.projection, ...cam.view, ...cam.model, ...s, r.left, r.top, r.width,
                 r.height].join(',');
    if (projected[side] && projected[side].key === key) return projected[side];
    // M = projection . view . model (column-major), applied to (x s0, y s1, z s2, 1).
    const M = new Float64Array(16);
    const mul = (A, B) => {
      const out = new Float64Array(16);
      for (let c = 0; c < 4; ++c) {
        for (let row = 0; row < 4; ++row) {
          let sum = 0;
          for (let k = 0; k < 4; ++k) sum += A[4 * k + row] * B[4 * c + k];
          out[4 * c + row] = sum;
        }
      }
      return out;
    };
    M.set(mul(cam.projection, mul(cam.view, cam.model)));
    const P = positions[side], n = P.x.length;
    const X = new Float32Array(n), Y = new Float32Array(n), iW = new Float32Array(n);
    for (let v = 0; v < n; ++v) {
      const x = P.x[v] * s[0], y = P.y[v] * s[1], z = P.z[v] * s[2];
      const w = M[3] * x + M[7] * y + M[11] * z + M[15];
      X[v] = r.left + (0.5 + 0.5 * (M[0] * x + M[4] * y + M[8] * z + M[12]) / w) * r.width;
      Y[v] = r.top + (0.5 - 0.5 * (M[1] * x + M[5] * y + M[9] * z + M[13]) / w) * r.height;
      iW[v] = 1 / w;
    }
    let lo = Infinity, hi = -Infinity;
    for (let v = 0; v < n; ++v) { lo = Math.min(lo, 1 / iW[v]); hi = Math.max(hi, 1 / iW[v]); }
    projected[side] = {key, X, Y, iW, rect: r, depthTolerance: 0.01 * (hi - lo) + 1e-9};
    return projected[side];
  }

  // The front-most triangle under (x, y) ({f, iw}: its 1/w there), or null.
  function frontMost(side, p, x, y) {
    const T = triangles[side], X = p.X, Y = p.Y, iW = p.iW;
    let best = null;
    for (let f = 0, m = T.i.length; f < m; ++f) {
      const a = T.i[f], b = T.j[f], c = T.k[f];
      const xa = X[a], xb = X[b], xc = X[c];
      if ((x < xa && x < xb && x < xc) || (x > xa && x > xb && x > xc)) continue;
      const ya = Y[a], yb = Y[b], yc = Y[c];
      if ((y < ya && y < yb && y < yc) || (y > ya && y > yb && y > yc)) continue;
      if (iW[a] <= 0 || iW[b] <= 0 || iW[c] <= 0) continue;  // behind the camera
      const det = (yb - yc) * (xa - xc) + (xc - xb) * (ya - yc);
      if (Math.abs(det) < 1e-12) continue;
      const w0 = ((yb - yc) * (x - xc) + (xc - xb) * (y - yc)) / det;
      const w1 = ((yc - ya) * (x - xc) + (xa - xc) * (y - yc)) / det;
      const w2 = 1 - w0 - w1;
      if (w0 < 0 || w1 < 0 || w2 < 0) continue;
      const iw = w0 * iW[a] + w1 * iW[b] + w2 * iW[c];  // 1/w is affine on screen
      if (!best || iw > best.iw) best = {f, iw};
    }
    return best;
  }

  // The vertex under (x, y): the corner of the front-most triangle nearest the cursor;
  // off the mesh, the nearest vertex within 10 pixels (plotly's pick radius) that no
  // triangle hides. Null if none.
  function vertexAt(side, p, x, y) {
    const T = triangles[side];
    const front = frontMost(side, p, x, y);
    if (front) {
      const f = front.f;
      let best = -1, dist = Infinity;
      for (const v of [T.i[f], T.j[f], T.k[f]]) {
        const d = Math.hypot(p.X[v] - x, p.Y[v] - y);
        if (d < dist) { dist = d; best = v; }
      }
      return best;
    }
    const near = [];
    for (let v = 0, n = p.X.length; v < n; ++v) {
      const d = Math.hypot(p.X[v] - x, p.Y[v] - y);
      if (d < 10) near.push([d, v]);
    }
    near.sort((a, b) => a[0] - b[0]);
    const seen = near.find(([, v]) => visible(side, p, v));
    return seen ? seen[1] : null;
  }

  // Whether vertex v is on the front-most surface where it is drawn.
  function visible(side, p, v) {
    if (p.iW[v] <= 0) return false;
    const front = frontMost(side, p, p.X[v], p.Y[v]);
    return !front || 1 / p.iW[v] <= 1 / front.iw + p.depthTolerance;
  }

  // The marker under (x, y) on a side: the pair's (or the pending end's) index k in the
  // marker trace and its vertex, or null. Its point and its label (above it) count, as
  // long as its vertex is not hidden by the mesh.
  function markerAt(side, p, x, y) {
    const c = side === 'source' ? 0 : 1;
    const ends = pairs.map(q => q[c]);
    if (pending && pending.side === side) ends.push(pending.v);
    if (!ends.length) return null;
    const font = PAGE.figure.data[MARKS[side]].textfont.size;
    let best = null, dist = Infinity;
    ends.forEach((v, k) => {
      const dx = x - p.X[v], dy = y - p.Y[v];
      const half = 0.32 * font * (k < pairs.length ? String(k).length : 3) + 3;
      const onPoint = Math.hypot(dx, dy) <= 7;
      const onLabel = Math.abs(dx) <= half && dy <= 0 && dy >= -(1.4 * font + 6);
      if (!onPoint && !onLabel) return;
      const d = Math.hypot(dx, dy);
      if (d < dist && visible(side, p, v)) { dist = d; best = {k, v}; }
    });
    return best;
  }

  // What is under the client point xy on a side, as a pick: {side, v} or {side, pair, v}.
  function hit(side, xy) {
    if (!xy) return null;
    const p = projection(side), r = p.rect;
    const [x, y] = xy;
    if (x < r.left || x > r.right || y < r.top || y > r.bottom) return null;
    const m = markerAt(side, p, x, y);
    if (m) return {side, pair: m.k, v: m.v};
    const v = vertexAt(side, p, x, y);
    return v === null ? null : {side, v};
  }

  function sideAt(xy) {
    for (const side of SIDES) {
      const r = gd._fullLayout[SCENE[side]]._scene.glplot.canvas.getBoundingClientRect();
      if (xy[0] >= r.left && xy[0] <= r.right && xy[1] >= r.top && xy[1] <= r.bottom) {
        return side;
      }
    }
    return null;
  }

  // ------------------------------------------------------------------------------------
  // The hover label (plotly's, with the trace's own template) and the ring

  let labelled = null;  // the pick the label and events are for

  // Label `h` (or nothing), and tell plotly_hover listeners, on every move as plotly
  // does; the label is made again only for another point or after a redraw (`force`:
  // plotly clears a scene's labels when it draws it).
  function label(h, force) {
    const same = h && labelled && h.side === labelled.side && h.v === labelled.v &&
                 h.pair === labelled.pair;
    if (!h) {
      if (labelled) {
        for (const side of SIDES) {
          Plotly.Fx.loneUnhover(gd._fullLayout[SCENE[side]]._scene.svgContainer);
        }
        gd.emit('plotly_unhover', {points: [point(labelled)]});
      }
      labelled = null;
      ring(null);
      return;
    }
    const pt = point(h);
    if (!same || force) {
      for (const side of SIDES) {
        Plotly.Fx.loneUnhover(gd._fullLayout[SCENE[side]]._scene.svgContainer);
      }
      const trace = pt.fullData, sc = gd._fullLayout[SCENE[h.side]]._scene;
      const p = projection(h.side), r = sc.container.getBoundingClientRect();
      const hl = trace.hoverlabel;
      Plotly.Fx.loneHover({
        trace, x: p.X[h.v] - r.left, y: p.Y[h.v] - r.top,
        color: hl.bgcolor, borderColor: hl.bordercolor, fontFamily: hl.font.family,
        fontSize: hl.font.size, fontColor: hl.font.color, nameLength: hl.namelength,
        textAlign: hl.align, hovertemplate: trace.hovertemplate, hovertemplateLabels: pt,
        eventData: [pt],
      }, {container: sc.svgContainer, gd});
      ring(h);
    }
    labelled = h;
    gd.emit('plotly_hover', {points: [pt]});
  }

  // The hovered point as plotly describes one to its event listeners.
  function point(h) {
    const curve = h.pair === undefined ? MESH[h.side] : MARKS[h.side];
    const index = h.pair === undefined ? h.v : h.pair;
    const trace = gd._fullData[curve], P = positions[h.side];
    const pt = {curveNumber: curve, pointNumber: index, x: P.x[h.v], y: P.y[h.v], z: P.z[h.v],
                data: trace._input, fullData: trace};
    if (h.pair !== undefined) pt.hovertext = trace.hovertext[index];
    else if (trace.customdata) pt.customdata = trace.customdata[h.v];  // a target drawn turned
    return pt;
  }

  function ring(h) {
    const el = $('ring');
    if (!h || h.pair !== undefined) { el.style.display = 'none'; return; }
    const p = projection(h.side);
    el.style.left = p.X[h.v] + 'px';
    el.style.top = p.Y[h.v] + 'px';
    el.style.display = 'block';
  }

  // ------------------------------------------------------------------------------------
  // Events

  guard();
  const initial = JSON.parse(JSON.stringify({scene: gd.layout.scene.camera,
                                             scene2: gd.layout.scene2.camera}));
  const views = {stacked: null};  // the cameras of the stacked scenes

  const onModebar = ev => ev.target.closest && ev.target.closest('.modebar');
  gd.addEventListener('mousemove', ev => {
    mouse = [ev.clientX, ev.clientY];
    if (ev.buttons) return;  // turning or moving a scene
    const side = onModebar(ev) ? null : sideAt(mouse);
    hover = side ? hit(side, mouse) : null;
    label(hover);
  });
  gd.addEventListener('mouseleave', () => { mouse = null; hover = null; label(null); });
  gd.addEventListener('wheel', () => { hover = null; label(null); }, {passive: true});
  gd.on('plotly_relayouting', () => { hover = null; label(null); });
  gd.addEventListener('pointerdown', ev => {
    down = ev.button === 0 && !onModebar(ev) ? [ev.clientX, ev.clientY] : null;
  }, true);
  gd.addEventListener('pointerup', ev => {
    if (!down) return;
    const moved = Math.hypot(ev.clientX - down[0], ev.clientY - down[1]);
    down = null;
    if (moved >= 5) return;
    mouse = [ev.clientX, ev.clientY];
    const side = sideAt(mouse);
    const h = side ? hit(side, mouse) : null;
    if (h) pick(h);
  }, true);
  // The scenes follow the size of their box (which the header and footer leave), not
  // only the window's. In a box taller than wide (a narrow window) the target goes
  // under the source, and each camera moves in until its mesh fills 85% of its scene
  // (the cameras are made for the scenes side by side); R goes back to these views.
  const work = gd.parentElement, targetTitle = work.querySelector('.dt-title:last-child');
  let stacked = false;
  const domains = {
    false: {'scene.domain': {x: [0, 0.495], y: [0, 1]}, 'scene2.domain': {x: [0.505, 1], y: [0, 1]}},
    true: {'scene.domain': {x: [0, 1], y: [0.51, 1]}, 'scene2.domain': {x: [0, 1], y: [0, 0.49]}},
  };

  function filled() {
    const cameras = {};
    for (const side of SIDES) {
      const p = projection(side), r = p.rect;
      let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
      for (let v = 0; v < p.X.length; ++v) {
        x0 = Math.min(x0, p.X[v]); x1 = Math.max(x1, p.X[v]);
        y0 = Math.min(y0, p.Y[v]); y1 = Math.max(y1, p.Y[v]);
      }
      // (the view is not centred on the mesh: its farthest side from the middle counts)
      const cx = r.left + r.width / 2, cy = r.top + r.height / 2;
      const share = Math.max(Math.max(cx - x0, x1 - cx) / r.width,
                             Math.max(cy - y0, y1 - cy) / r.height) * 2 / 0.85;
      const cam = JSON.parse(JSON.stringify(initial[SCENE[side]]));
      for (const c of 'xyz') cam.eye[c] *= share;
      cameras[SCENE[side] + '.camera'] = cam;
    }
    return cameras;
  }

  function fit() {
    const L = gd._fullLayout;
    const tall = gd.clientWidth < gd.clientHeight;
    targetTitle.style.top = tall ? `${gd.offsetTop + 0.51 * gd.clientHeight}px` : '';
    if (tall === stacked) {
      const r = gd.getBoundingClientRect();  // (plotly keeps fractions of pixels)
      if (Math.abs(r.width - L.width) > 0.5 || Math.abs(r.height - L.height) > 0.5) {
        Plotly.Plots.resize(gd);
      }
      return;
    }
    stacked = tall;
    work.classList.toggle('dt-stacked', tall);
    hover = null;
    label(null);
    const side = {'scene.camera': initial.scene, 'scene2.camera': initial.scene2};
    // (measured once the scenes have been drawn in their new boxes)
    const frame = () => new Promise(done => requestAnimationFrame(done));
    Plotly.relayout(gd, {...domains[tall], ...side}).then(frame).then(frame)
      .then(() => (tall ? Plotly.relayout(gd, views.stacked = filled()) : null));
  }
  new ResizeObserver(fit).observe(gd);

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
      hover = null;
      label(null);
      Plotly.relayout(gd, stacked ? views.stacked
                                  : {'scene.camera': initial.scene, 'scene2.camera': initial.scene2});
    }
  });
  window.addEventListener('beforeunload', ev => {
    if (JSON.stringify(pairs) !== saved) { ev.preventDefault(); ev.returnValue = ''; }
  });
  redraw();
  gd.dataset.ready = '1';
});
