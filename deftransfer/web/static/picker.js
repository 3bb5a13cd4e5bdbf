// The marker picker (deftransfer markers): click pairs of vertices on two meshes.
//
// PAGE.picker: {markers (the pairs to start from), mirror ({source, target}: the
// vertex each vertex mirrors to, or null), n (vertex counts), parts ({source, target}:
// names, of_triangle, kind, pieces, triangles, inner: see deftransfer.web.picker_parts),
// header (of the saved file), guide ({vertices, names, order}: the source's landmarks to
// ask for on the target in turn, or null), colors}. Traces: 0, 1 the source and target meshes (in
// scenes 'scene' and 'scene2'), 2, 3 their marker points.
//
// A click on a mesh always picks the vertex under the cursor. The pair numbers are
// HTML labels over the scenes (none catches the mouse): placed so that none overlaps
// another, nearest first, faded with depth; the one under the cursor shows the whole
// pair; Shift+click on it (or a click where it is the only thing under the cursor)
// selects its pair.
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
  if (!PAGE.picker.mirror) $('mirror').title = 'no plane of mirror symmetry found on both meshes';
  if (PAGE.picker.guide) $('skip').hidden = $('guide').hidden = false;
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
  let hover = null;        // {side, v}: the vertex under the cursor
  let history = [];         // snapshots to undo to (see `snapshot`)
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

  // What to do next. This is the one place that decides it: a guided flow (a list of
  // landmarks to place in order) replaces `nextStep` and reads the same state.
  const steps = {
    nextStep() {
      if (pending) {
        const other = pending.side === 'source' ? 'target' : 'source';
        return `${pending.side} v ${pending.v} picked: now click its ${other} vertex (Esc cancels)`;
      }
      if (selected >= 0) {
        const [s, t] = pairs[selected];
        return `pair ${selected} (${s} → ${t}) selected: click a vertex to move that end; ` +
               'Del deletes, M mirrors, Esc deselects';
      }
      return pairs.length ? 'Click a source or target vertex to start a new pair'
                          : 'Click a source vertex, then its target vertex, to add the first pair';
    },
  };

  // ------------------------------------------------------------------------------------
  // The guided flow: the source's landmarks (PICKER.guide), asked for on the target one
  // after another in the guide's order. A landmark is placed when a pair starts at its
  // vertex (however that pair was made: a click on the target while it is asked for, the
  // usual two clicks, the mirror helper), skipped when N passed it (until it is placed or
  // chosen again), and left otherwise. `current` is the one asked for (-1: none left).

  const G = PICKER.guide;
  const guide = G && {current: -1, skipped: new Set(),
                      of: new Map(G.vertices.map((v, i) => [v, i]))};

  function isPlaced(i) {
    return usedBy('source', G.vertices[i], -1) >= 0;
  }

  // The first landmark after `after` (in the guide's order, round to the start) neither
  // placed nor skipped, or -1.
  function nextLandmark(after) {
    const n = G.order.length, at = G.order.indexOf(after);
    for (let j = 1; j <= n; ++j) {
      const i = G.order[(at + j) % n];
      if (!isPlaced(i) && !guide.skipped.has(i)) return i;
    }
    return -1;
  }

  // After any change: a landmark placed is passed, and one left is asked for.
  function settleGuide() {
    if (G && (guide.current < 0 || isPlaced(guide.current))) {
      guide.current = nextLandmark(guide.current);
    }
  }

  function tally() {
    const n = G.vertices.length;
    const placed = G.vertices.filter((_, i) => isPlaced(i)).length;
    const skipped = [...guide.skipped].filter(i => !isPlaced(i)).length;
    return {n, placed, skipped, left: n - placed - skipped};
  }

  if (G) {
    const free = steps.nextStep;
    steps.nextStep = () => {
      if (pending || selected >= 0) return free();
      const {n, placed, skipped} = tally();
      const done = `${placed} of ${n} placed` + (skipped ? `, ${skipped} skipped` : '');
      const c = guide.current;
      if (c < 0) {
        return skipped ? `${done}: click a skipped landmark in the list to place it, or Save (S)`
                       : `all ${n} landmarks placed: check them, then Save (S)`;
      }
      // (the mirror helper places the counterparts of the landmarks placed)
      const mirrorable = PICKER.mirror && pairs.some(p => {
        const j = guide.of.get(PICKER.mirror.source[p[0]]);
        return guide.of.has(p[0]) && j !== undefined && !isPlaced(j);
      });
      return `Click the target's ${G.names[c]} (${c + 1} of ${n}) · N skips it · ${done}` +
        (mirrorable ? ' · Shift+M mirrors the placed ones onto the other side' : '');
    };
  }

  function skip() {
    if (!G) return;
    if (guide.current < 0) { say('no landmark left to skip', true); return; }
    remember();
    const c = guide.current;
    guide.skipped.add(c);
    guide.current = nextLandmark(c);
    pending = null;
    selected = -1;
    redraw();
  }

  // A row of the landmarks list: ask for that landmark (or select its pair).
  function choose(i) {
    if (isPlaced(i)) { select(usedBy('source', G.vertices[i], -1)); return; }
    remember();
    guide.skipped.delete(i);
    guide.current = i;
    pending = null;
    selected = -1;
    redraw();
  }

  function guideList() {
    if (!G) return;
    const ol = $('landmarks');
    ol.innerHTML = '';
    for (const i of G.order) {
      const placed = isPlaced(i), skipped = !placed && guide.skipped.has(i);
      const state = placed ? 'placed' : skipped ? 'skipped' : i === guide.current ? 'current'
        : 'left';
      const li = document.createElement('li');
      li.dataset.landmark = i;
      li.className = state;
      li.title = `${i + 1} of ${G.names.length}: ${G.names[i]} (${state})`;
      li.innerHTML = `<span class="k">${i + 1}</span><span class="pair"></span>` +
        `<span class="state">${placed ? '✓' : skipped ? 'skipped' : state === 'current'
          ? '◀' : ''}</span>`;
      li.querySelector('.pair').textContent = G.names[i];
      li.addEventListener('click', () => choose(i));
      ol.appendChild(li);
    }
    const {n, placed, skipped, left} = tally();
    $('guide-count').textContent = `Landmarks: ${placed} of ${n} placed` +
      (skipped ? `, ${skipped} skipped` : '') + (left ? `, ${left} left` : '');
    $('skip').disabled = guide.current < 0;
    const cur = ol.querySelector('li.current');
    if (cur) cur.scrollIntoView({block: 'nearest'});
  }

  function prompt() {
    say(steps.nextStep());
  }

  function plural(n, what) {
    return `${n} ${what}${n === 1 ? '' : 's'}`;
  }

  // What undo goes back to: the pairs (and the guide's state).
  function snapshot() {
    return JSON.stringify(G ? {pairs, current: guide.current, skipped: [...guide.skipped]}
                            : pairs);
  }

  function restore(text) {
    const state = JSON.parse(text);
    if (!G) { pairs = state; return; }
    pairs = state.pairs;
    guide.current = state.current;
    guide.skipped = new Set(state.skipped);
  }

  function remember() {
    history.push(snapshot());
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
    $('mirror').disabled = !PICKER.mirror || pairs.length === 0;
    const sel = ol.querySelector('li.selected');
    if (sel) sel.scrollIntoView({block: 'nearest'});
    guideList();
  }

  // ------------------------------------------------------------------------------------
  // The parts: each mesh's list, shown and pickable, and what that makes of each
  // triangle and vertex (the pairs do not change with them)

  const PARTS = PICKER.parts;
  const shown = {}, pickable = {};          // per part
  const triState = {}, vertState = {};      // 0 hidden, 1 shown, 2 shown and pickable
  for (const side of SIDES) {
    shown[side] = PARTS[side].names.map(() => true);
    pickable[side] = PARTS[side].inner.map(inner => !inner);
  }

  function partStates(side) {
    const of = PARTS[side].of_triangle, T = triangles[side];
    const tri = new Uint8Array(of.length), vert = new Uint8Array(positions[side].x.length);
    for (let f = 0; f < of.length; ++f) {
      const k = of[f];
      const state = shown[side][k] ? (pickable[side][k] ? 2 : 1) : 0;
      tri[f] = state;
      for (const v of [T.i[f], T.j[f], T.k[f]]) if (state > vert[v]) vert[v] = state;
    }
    triState[side] = tri;
    vertState[side] = vert;
    delete projected[side];
  }

  // The mesh trace of a side without its hidden parts.
  function drawParts(side) {
    const T = triangles[side], tri = triState[side];
    const I = [], J = [], K = [];
    for (let f = 0; f < tri.length; ++f) {
      if (tri[f]) { I.push(T.i[f]); J.push(T.j[f]); K.push(T.k[f]); }
    }
    restyle({i: [I], j: [J], k: [K]}, [MESH[side]]);
  }

  function partsList() {
    const box = $('parts');
    box.innerHTML = '';
    for (const side of SIDES) {
      const P = PARTS[side];
      const d = document.createElement('details');
      d.className = 'dt-side';
      d.open = P.names.length <= 16;
      const what = P.kind === 'piece' ? 'connected piece' : P.kind;
      d.innerHTML = `<summary>${side}: ${plural(P.names.length, 'part')}` +
        (P.names.length > 1 ? ` <span class="inner">(${what}s)</span>` : '') + '</summary>';
      P.names.forEach((name, k) => {
        const row = document.createElement('div');
        row.className = 'dt-part' + (shown[side][k] ? '' : ' off');
        row.dataset.side = side;
        row.dataset.part = k;
        const pieces = P.pieces[k] > 1 ? ` (${P.pieces[k]} pieces)` : '';
        const title = `${name}: ${P.triangles[k].toLocaleString()} triangles${pieces}` +
          (P.inner[k] ? '; small and enclosed: it starts shown but not pickable' : '');
        row.innerHTML = '<input type="checkbox" class="show" title="show this part">' +
          '<input type="checkbox" class="pick" title="clicks can land on this part">' +
          `<span class="name" title="${title.replace(/"/g, '&quot;')}"></span>`;
        row.querySelector('.name').textContent = name + pieces;
        row.querySelector('.show').checked = shown[side][k];
        const pick = row.querySelector('.pick');
        pick.checked = pickable[side][k];
        pick.disabled = !shown[side][k];
        d.appendChild(row);
      });
      box.appendChild(d);
    }
  }

  $('parts').addEventListener('change', ev => {
    const row = ev.target.closest('.dt-part');
    if (!row) return;
    const side = row.dataset.side, k = Number(row.dataset.part);
    ev.target.blur();  // (so that the keys go to the page again)
    if (ev.target.classList.contains('show')) {
      if (!ev.target.checked && shown[side].filter(Boolean).length === 1) {
        ev.target.checked = true;
        say(`${PARTS[side].names[k]} is the only part of the ${side} shown: show another first`,
            true);
        return;
      }
      shown[side][k] = ev.target.checked;
      partStates(side);
      drawParts(side);
    } else {
      pickable[side][k] = ev.target.checked;
      partStates(side);
    }
    partsList();
    hover = null;
    label(null);
    markers();
    placeLabels();
  });

  // ------------------------------------------------------------------------------------
  // The marker traces

  // Plotly.restyle plots every 3D scene again: gl3d's scene.plot calls update() on each
  // of the scene's trace objects (a mesh's rebuilds its WebGL buffers and normals) and
  // then draws the scene, so a click used to upload and draw both meshes again. Only
  // the marker traces ever change here (and a mesh when a part is shown or hidden):
  // while they are restyled, the trace objects of the other traces keep what they
  // have, and a scene none of whose traces is restyled is not drawn. (The page's
  // picking replaces plotly's, so no pick buffer is drawn.)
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

  const none = JSON.stringify([[], [], [], []]);
  const drawn = {source: none, target: none};  // what each marker trace shows

  // The ends of the pairs on a side (and the pending end, and a guide's landmarks not
  // placed): [{k, v, text, full, color?, size?, rank?}], k the pair's index (-1: the
  // pending end, -2: a landmark; only the one asked for is labelled, by its number).
  function ends(side) {
    const c = side === 'source' ? 0 : 1;
    const named = p => (G && guide.of.has(p[0]) ? ` (${G.names[guide.of.get(p[0])]})` : '');
    const out = pairs.map((p, k) => ({k, v: p[c], text: String(k),
                                      full: `${k}: ${p[0]} → ${p[1]}${named(p)}`}));
    if (pending && pending.side === side) {
      out.push({k: -1, v: pending.v, text: 'new', full: `new pair: ${side} v ${pending.v}`});
    }
    if (G && side === 'source') {
      for (const i of G.order) {
        if (isPlaced(i)) continue;
        const asked = i === guide.current;
        out.push({k: -2, v: G.vertices[i], text: asked ? String(i + 1) : '',
                  full: `${i + 1}: ${G.names[i]}` + (guide.skipped.has(i) ? ' (skipped)' : ''),
                  color: asked ? C.pending : C.landmark, size: asked ? 8 : 4,
                  rank: asked ? 2 : 0});
      }
    }
    return out;
  }

  function markers() {
    const changed = [];
    const update = {x: [], y: [], z: [], hovertext: [], 'marker.color': [], 'marker.size': []};
    for (const side of SIDES) {
      // (an end on a hidden part is not drawn; the pair stays)
      const es = (G && side === 'source' ? guidePoints() : ends(side))
        .filter(e => vertState[side][e.v] > 0);
      const vs = es.map(e => e.v);
      const hov = es.map(e => e.full);
      const col = es.map(e => e.color ||
        (e.k < 0 ? C.pending : e.k === selected ? C.selected : C[side]));
      const size = es.map(e => e.size || (e.k < 0 || e.k === selected ? 8 : 5));
      const key = JSON.stringify([vs, hov, col, size]);
      if (key === drawn[side]) continue;
      drawn[side] = key;
      changed.push(MARKS[side]);
      const P = positions[side];
      update.x.push(vs.map(v => P.x[v]));
      update.y.push(vs.map(v => P.y[v]));
      update.z.push(vs.map(v => P.z[v]));
      update.hovertext.push(hov);
      update['marker.color'].push(col); update['marker.size'].push(size);
    }
    if (changed.length) restyle(update, changed);
  }

  // The source's points in the guided flow: every landmark, placed or not, in one colour
  // (the labels tell which is placed and which is asked for: so a click on the target
  // does not draw the source scene again, a 50k-triangle head on software WebGL), then
  // the source ends of the other pairs and the pending end.
  function guidePoints() {
    const out = G.vertices.map((v, i) => {
      const k = usedBy('source', v, -1);
      const big = k >= 0 && k === selected;
      return {k: -2, v, full: `${i + 1}: ${G.names[i]}`, size: big ? 8 : 5,
              color: big ? C.selected : C.landmark};
    });
    const others = ends('source').filter(e => e.k === -1 || (e.k >= 0 && !guide.of.has(e.v)));
    return out.concat(others);
  }

  // Show the pairs (and the pending end); `message` replaces the prompt.
  function redraw(message) {
    settleGuide();
    markers();
    list();
    placeLabels();
    if (message) say(message, true);
    else prompt();
    if (hover) hover = hit(hover.side, mouse);
    label(hover, true);
    gd.dispatchEvent(new CustomEvent('dt-pairs', {detail: {pairs, selected, pending}}));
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

  // A click on the vertex {side, v}.
  function pick(h) {
    // With one end of a new pair picked, a click on the other mesh completes the pair,
    // also on a vertex that is in a pair already: a target vertex may be in several
    // pairs (the list flags it).
    if (pending && pending.side !== h.side) {
      const s = h.side === 'source' ? h.v : pending.v;
      const t = h.side === 'target' ? h.v : pending.v;
      pending = null;
      add(s, t);
      return;
    }
    const {side, v} = h;
    if (G && side === 'target' && selected < 0 && guide.current >= 0) {
      add(G.vertices[guide.current], v);  // the landmark asked for
      return;
    }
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
      say(`source v ${v} is already in pair ${usedBy('source', v, -1)}; select it ` +
          '(Shift+click its label or click its row) to change it', true);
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
      if (!before) { say('add a pair to mirror first', true); return; }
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
    restore(history.pop());
    selected = -1;
    pending = null;
    redraw();
    say(`undone: ${steps.nextStep()}`);
  }

  function yaml() {
    const named = p => (G && guide.of.has(p[0])
      ? ` ${G.names[guide.of.get(p[0])]} (landmark ${guide.of.get(p[0]) + 1})` : '');
    return PICKER.header + 'markers:\n' +
      pairs.map((p, k) => `  - "${p[0]}:${p[1]}"  # ${k}${named(p)}\n`).join('');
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

  // Plot positions and triangles of each mesh, as plotly holds them (the triangles
  // copied: the trace's are restyled to the shown parts).
  const positions = {}, triangles = {};
  for (const side of SIDES) {
    const t = gd._fullData[MESH[side]];
    positions[side] = {x: t.x, y: t.y, z: t.z};
    triangles[side] = {i: Int32Array.from(t.i), j: Int32Array.from(t.j),
                       k: Int32Array.from(t.k)};
  }

  // Each mesh's vertices on screen (X, Y in client pixels, 1/w for depth), kept until
  // the camera or the scene's place changes.
  const projected = {};
  for (const side of SIDES) partStates(side);

  function mul(A, B) {  // 4x4, column-major
    const out = new Float64Array(16);
    for (let c = 0; c < 4; ++c) {
      for (let row = 0; row < 4; ++row) {
        let sum = 0;
        for (let k = 0; k < 4; ++k) sum += A[4 * k + row] * B[4 * c + k];
        out[4 * c + row] = sum;
      }
    }
    return out;
  }

  // What a side's view is drawn from, as numbers: its camera's matrices, its data scale
  // and where its canvas is (into `out`, so that `follow` allocates nothing a frame).
  const VIEW_SIZE = 16 * 3 + 3 + 4;
  function viewOf(side, out = new Float64Array(VIEW_SIZE)) {
    const sc = gd._fullLayout[SCENE[side]]._scene;
    const cam = sc.glplot.cameraParams, s = sc.dataScale;
    const r = sc.glplot.canvas.getBoundingClientRect();
    out.set(cam.projection, 0);
    out.set(cam.view, 16);
    out.set(cam.model, 32);
    out.set(s, 48);
    out[51] = r.left;
    out[52] = r.top;
    out[53] = r.width;
    out[54] = r.height;
    return out;
  }

  // Whether two views are the same, to within `tolerance` (relative; 0: exactly).
  function sameView(a, b, tolerance) {
    if (!a || a.length !== b.length) return false;
    for (let j = 0; j < a.length; ++j) {
      if (Math.abs(a[j] - b[j]) > tolerance * (1 + Math.abs(a[j]))) return false;
    }
    return true;
  }

  function projection(side) {
    const sc = gd._fullLayout[SCENE[side]]._scene;
    const cam = sc.glplot.cameraParams, s = sc.dataScale;
    const r = sc.glplot.canvas.getBoundingClientRect();
    const view = viewOf(side);
    if (projected[side] && sameView(projected[side].view, view, 0)) return projected[side];
    // M = projection . view . model (column-major), applied to (x s0, y s1, z s2, 1).
    const M = mul(cam.projection, mul(cam.view, cam.model));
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
    projected[side] = {view, X, Y, iW, rect: r, near: lo, far: hi,
                       depthTolerance: 0.01 * (hi - lo) + 1e-9};
    return projected[side];
  }

  // The front-most shown triangle under (x, y) and the front-most pickable one
  // ({f, iw}: its 1/w there, or null each).
  function frontMost(side, p, x, y) {
    const T = triangles[side], X = p.X, Y = p.Y, iW = p.iW, tri = triState[side];
    let front = null, pick = null;
    for (let f = 0, m = T.i.length; f < m; ++f) {
      if (!tri[f]) continue;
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
      if (!front || iw > front.iw) front = {f, iw};
      if (tri[f] === 2 && (!pick || iw > pick.iw)) pick = {f, iw};
    }
    return {front, pick};
  }

  // How far behind a part that is shown but not pickable (lashes over an eyelid) a
  // click still reaches the pickable surface: a fraction of the mesh's depth on screen.
  // Deeper (the socket behind an eyeball), the click picks nothing.
  const THROUGH = 0.05;

  // The vertex under (x, y): the corner nearest the cursor of the front-most pickable
  // triangle (unless a part that is not pickable lies well in front of it); off the
  // mesh, the nearest pickable vertex within 10 pixels (plotly's pick radius) that no
  // triangle hides. {v} or {blocked: part} (a part that is not pickable is there), or
  // null.
  function vertexAt(side, p, x, y) {
    const T = triangles[side];
    const {front, pick} = frontMost(side, p, x, y);
    if (front) {
      if (!pick || 1 / pick.iw - 1 / front.iw > THROUGH * (p.far - p.near)) {
        return {blocked: PARTS[side].of_triangle[front.f]};
      }
      const f = pick.f;
      let best = -1, dist = Infinity;
      for (const v of [T.i[f], T.j[f], T.k[f]]) {
        const d = Math.hypot(p.X[v] - x, p.Y[v] - y);
        if (d < dist) { dist = d; best = v; }
      }
      return {v: best};
    }
    const near = [];
    const vert = vertState[side];
    for (let v = 0, n = p.X.length; v < n; ++v) {
      if (vert[v] !== 2) continue;
      const d = Math.hypot(p.X[v] - x, p.Y[v] - y);
      if (d < 10) near.push([d, v]);
    }
    near.sort((a, b) => a[0] - b[0]);
    const seen = near.find(([, v]) => visible(side, p, v));
    return seen ? {v: seen[1]} : null;
  }

  // Whether vertex v is on the front-most shown surface where it is drawn (kept with
  // the projection: the labels ask again after every click).
  function visible(side, p, v) {
    if (p.iW[v] <= 0 || !vertState[side][v]) return false;
    if (!p.seen) p.seen = new Map();
    if (!p.seen.has(v)) {
      const {front} = frontMost(side, p, p.X[v], p.Y[v]);
      p.seen.set(v, !front || 1 / p.iW[v] <= 1 / front.iw + p.depthTolerance);
    }
    return p.seen.get(v);
  }

  // What the client point xy picks on a side: {side, v}, {side, blocked: part}, or null.
  function hit(side, xy) {
    if (!xy) return null;
    const p = projection(side), r = p.rect;
    const [x, y] = xy;
    if (x < r.left || x > r.right || y < r.top || y > r.bottom) return null;
    const h = vertexAt(side, p, x, y);
    return h && {side, ...h};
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
  // The pair labels: placed over the scenes, nearest first, each where it overlaps no
  // label placed before it (above its point, else right, left, below, or a corner);
  // one that finds no place is left out (its point stays), and a far one is faded.

  const overlay = $('marker-labels');
  const askedEl = $('asked');
  const placed = {source: [], target: []};  // [{k, v, box: [x0, y0, x1, y1], el, full}]
  const LABEL_H = 14;
  const measure = document.createElement('canvas').getContext('2d');
  measure.font = 'bold 12px system-ui, sans-serif';
  const widths = new Map();
  const widthOf = text => {
    if (!widths.has(text)) widths.set(text, Math.ceil(measure.measureText(text).width) + 4);
    return widths.get(text);
  };
  let showLabels = true;

  function placeLabels() {
    overlay.textContent = '';
    overlay.appendChild(askedEl);
    for (const side of SIDES) placed[side] = [];
    if (!showLabels) return;
    for (const side of SIDES) {
      const p = projection(side), r = p.rect, boxes = [];
      const es = ends(side).filter(e => e.v < p.X.length && visible(side, p, e.v) &&
        p.X[e.v] >= r.left && p.X[e.v] <= r.right && p.Y[e.v] >= r.top && p.Y[e.v] <= r.bottom);
      // the pending end and the selected pair first, then nearest first
      const rank = e => (e.rank !== undefined ? e.rank : e.k < 0 ? 2 : e.k === selected ? 1 : 0);
      es.sort((a, b) => rank(b) - rank(a) || p.iW[b.v] - p.iW[a.v]);
      // (every point is kept clear too: a label does not cover another's point)
      const dots = es.map(e => [p.X[e.v] - 3, p.Y[e.v] - 3, p.X[e.v] + 3, p.Y[e.v] + 3]);
      const span = Math.max(p.far - p.near, 1e-9);
      for (const e of es) {
        if (!e.text) {  // (a guide's landmark: its point shows its name on hover)
          placed[side].push({side, k: e.k, v: e.v, box: null, el: null, text: e.text,
                             full: e.full, color: e.color});
          continue;
        }
        const x = p.X[e.v], y = p.Y[e.v], w = widthOf(e.text), h = LABEL_H;
        const tries = [[-w / 2, -h - 4], [5, -h / 2], [-w - 5, -h / 2], [-w / 2, 4],
                       [4, -h - 2], [-w - 4, -h - 2], [4, 2], [-w - 4, 2]];
        let box = null;
        for (const [dx, dy] of tries) {
          const b = [x + dx, y + dy, x + dx + w, y + dy + h];
          if (b[0] < r.left || b[2] > r.right || b[1] < r.top || b[3] > r.bottom) continue;
          const clash = q => b[0] < q[2] && q[0] < b[2] && b[1] < q[3] && q[1] < b[3];
          if (boxes.some(clash) || dots.some((q, j) => es[j] !== e && clash(q))) continue;
          box = b;
          break;
        }
        if (!box) {  // (no label: its point still shows the whole pair on hover)
          placed[side].push({side, k: e.k, v: e.v, box: null, el: null, text: e.text,
                             full: e.full});
          continue;
        }
        boxes.push(box);
        const el = document.createElement('span');
        el.className = 'dt-label' + (e.k === selected && e.k >= 0 ? ' sel' : '');
        el.dataset.side = side;
        el.dataset.pair = e.k;
        el.textContent = e.text;
        el.style.color = e.color || (e.k < 0 ? C.pending : C[side]);
        el.style.transform = `translate(${box[0]}px, ${box[1]}px)`;
        // nearest fully opaque, the far side of the mesh at 35 %
        const depth = (1 / p.iW[e.v] - p.near) / span;
        el.style.opacity = (1 - 0.65 * Math.min(1, Math.max(0, depth))).toFixed(2);
        overlay.appendChild(el);
        placed[side].push({side, k: e.k, v: e.v, box, el, text: e.text, full: e.full});
      }
    }
    // (the label under the cursor, if any, shows its whole pair again)
    hot = null;
    const side = mouse && sideAt(mouse);
    if (side) heat(labelAt(side, ...mouse));
    askedRing();
  }

  // A ring around the landmark asked for (where it is seen).
  function askedRing() {
    const el = $('asked');
    const v = G && guide.current >= 0 ? G.vertices[guide.current] : -1;
    const p = v >= 0 && showLabels ? projection('source') : null;
    if (!p || !visible('source', p, v)) { el.style.display = 'none'; return; }
    el.style.borderColor = C.pending;
    el.style.transform = `translate(${p.X[v]}px, ${p.Y[v]}px)`;
    el.style.display = 'block';
  }

  // The label (or a labelled point) under (x, y) on a side, or null.
  function labelAt(side, x, y) {
    for (const q of placed[side]) {
      if (!q.box) continue;
      const [x0, y0, x1, y1] = q.box;
      if (x >= x0 && x <= x1 && y >= y0 && y <= y1) return q;
    }
    const p = projected[side];
    if (!p) return null;
    for (const q of placed[side]) {
      if (Math.hypot(p.X[q.v] - x, p.Y[q.v] - y) <= 6) return q;
    }
    return null;
  }

  let hot = null;  // the label that shows its whole pair (under the cursor)

  function heat(q) {
    if (q === hot) return;
    if (hot && hot.box) { hot.el.classList.remove('hot'); hot.el.textContent = hot.text; }
    if (hot && !hot.box) { hot.el.remove(); hot.el = null; }
    hot = q;
    if (!q) return;
    if (!q.box) {  // a point left without a label: its label, beside it, for now
      const p = projected[q.side];
      q.el = document.createElement('span');
      q.el.className = 'dt-label';
      q.el.style.color = q.color || (q.k < 0 ? C.pending : C[q.side]);
      q.el.style.transform = `translate(${p.X[q.v] + 6}px, ${p.Y[q.v] - LABEL_H - 2}px)`;
      overlay.appendChild(q.el);
    }
    q.el.classList.add('hot');
    q.el.textContent = q.full;
  }

  // The labels follow the cameras: hidden while a view moves, placed again once it
  // has stood still for a moment (a camera's matrices are compared on every frame, to
  // a rounding error: plotly sets a scene's camera again when a trace is restyled, its
  // view matrix then differing in the 16th digit, and labels placed again for that
  // flickered after every click and dropped the label under the cursor). A view moves
  // only on input (a drag, the wheel), a relayout or a resize, so `follow` runs from
  // any of them (`wake`) until the views have stood still and each scene draws its
  // layout's camera, and sleeps in between (a page left open compares no cameras;
  // plotly's own loop still asks for every frame).
  const views = {source: null, target: null};
  const now = new Float64Array(VIEW_SIZE);
  let still = 0, following = false;
  function follow() {
    let moved = false;
    for (const side of SIDES) {
      if (!sameView(viewOf(side, now), views[side], 1e-9)) {
        views[side] = now.slice();
        moved = true;
      }
    }
    if (moved) {
      overlay.classList.add('dt-moving');
      still = 0;
    } else if (++still === 6 && overlay.classList.contains('dt-moving')) {
      placeLabels();
      overlay.classList.remove('dt-moving');
    }
    // (a relayout's camera is drawn some frames later: until then the view will move)
    following = still < 6 || !SIDES.every(isDrawn);
    if (following) requestAnimationFrame(follow);
  }

  function wake() {
    still = 0;
    if (!following && views.source) {  // (from the first fit's end: `refit`)
      following = true;
      requestAnimationFrame(follow);
    }
  }

  // ------------------------------------------------------------------------------------
  // The hover label (plotly's, with the trace's own template) and the ring

  let labelled = null;  // the pick the label and events are for

  // Label `h` (a vertex, or nothing), and tell plotly_hover listeners, on every move as
  // plotly does; the label is made again only for another vertex or after a redraw
  // (`force`: plotly clears a scene's labels when it draws it).
  function label(h, force) {
    if (h && h.v === undefined) h = null;
    const same = h && labelled && h.side === labelled.side && h.v === labelled.v;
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

  // The hovered vertex as plotly describes a point to its event listeners.
  function point(h) {
    const curve = MESH[h.side];
    const trace = gd._fullData[curve], P = positions[h.side];
    const pt = {curveNumber: curve, pointNumber: h.v, x: P.x[h.v], y: P.y[h.v], z: P.z[h.v],
                data: trace._input, fullData: trace};
    if (trace.customdata) pt.customdata = trace.customdata[h.v];  // a target drawn turned
    return pt;
  }

  function ring(h) {
    const el = $('ring');
    if (!h) { el.style.display = 'none'; return; }
    const p = projection(h.side);
    el.style.left = p.X[h.v] + 'px';
    el.style.top = p.Y[h.v] + 'px';
    el.style.display = 'block';
  }

  // ------------------------------------------------------------------------------------
  // Fitting the views: each camera moves along its line of sight until the scene's box
  // (the mesh and its axes' ticks) fills its scene, for the scene's own shape; below a
  // width where the scenes side by side would show the meshes smaller than one under
  // the other, they are stacked.

  const initial = JSON.parse(JSON.stringify({scene: gd.layout.scene.camera,
                                             scene2: gd.layout.scene2.camera}));
  const domains = {
    false: {'scene.domain': {x: [0, 0.495], y: [0, 1]}, 'scene2.domain': {x: [0.505, 1], y: [0, 1]}},
    true: {'scene.domain': {x: [0, 1], y: [0.51, 1]}, 'scene2.domain': {x: [0, 1], y: [0, 0.49]}},
  };
  const TICKS = 34;  // pixels a box's tick labels take beyond it

  function lookAt(eye, center, up) {  // gl-matrix's, column-major
    const z = [eye.x - center.x, eye.y - center.y, eye.z - center.z];
    const norm = a => { const l = Math.hypot(...a) || 1; return a.map(c => c / l); };
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                             a[0] * b[1] - a[1] * b[0]];
    const zn = norm(z), xn = norm(cross([up.x, up.y, up.z], zn)), yn = cross(zn, xn);
    const e = [eye.x, eye.y, eye.z], dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    return Float64Array.from([xn[0], yn[0], zn[0], 0, xn[1], yn[1], zn[1], 0,
                              xn[2], yn[2], zn[2], 0, -dot(xn, e), -dot(yn, e), -dot(zn, e), 1]);
  }

  // The camera `cam` moved along its line of sight so that the box of the side's mesh
  // fills a scene of w x h pixels, and the size the mesh is then drawn at (pixels).
  function fitted(side, cam, w, h) {
    const sc = gd._fullLayout[SCENE[side]]._scene, s = sc.dataScale;
    const P = positions[side];
    const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let v = 0; v < P.x.length; ++v) {
      if (!vertState[side][v]) continue;
      const q = [P.x[v], P.y[v], P.z[v]];
      for (let d = 0; d < 3; ++d) { lo[d] = Math.min(lo[d], q[d]); hi[d] = Math.max(hi[d], q[d]); }
    }
    const V = mul(lookAt(cam.eye, cam.center, cam.up), sc.glplot.cameraParams.model);
    // perspective: x_ndc = f / aspect * x / -z, y_ndc = f * y / -z
    const f = sc.glplot.cameraParams.projection[5], fx = f * h / w;
    const ax = Math.max(0.2, 1 - 2 * TICKS / w), ay = Math.max(0.2, 1 - 2 * TICKS / h);
    const D = Math.hypot(cam.eye.x - cam.center.x, cam.eye.y - cam.center.y,
                         cam.eye.z - cam.center.z);
    let need = -Infinity;  // how far the camera must move back (view units)
    const corners = [];
    for (let c = 0; c < 8; ++c) {
      const q = [c & 1 ? hi[0] : lo[0], c & 2 ? hi[1] : lo[1], c & 4 ? hi[2] : lo[2]];
      const x = q[0] * s[0], y = q[1] * s[1], z = q[2] * s[2];
      const vx = V[0] * x + V[4] * y + V[8] * z + V[12];
      const vy = V[1] * x + V[5] * y + V[9] * z + V[13];
      const vz = V[2] * x + V[6] * y + V[10] * z + V[14];
      corners.push([vx, vy, vz]);
      need = Math.max(need, fx * Math.abs(vx) / ax + vz, f * Math.abs(vy) / ay + vz);
    }
    const k = Math.max(0.05, 1 + need / D);
    const shift = (k - 1) * D;
    // (the size it is drawn at: the diagonal of its box on screen, in pixels)
    let sx = 0, sy = 0;
    for (const [vx, vy, vz] of corners) {
      const depth = -(vz - shift);
      sx = Math.max(sx, fx * Math.abs(vx) / depth * w / 2);
      sy = Math.max(sy, f * Math.abs(vy) / depth * h / 2);
    }
    const size = Math.hypot(sx, sy);
    const eye = {x: cam.center.x + k * (cam.eye.x - cam.center.x),
                 y: cam.center.y + k * (cam.eye.y - cam.center.y),
                 z: cam.center.z + k * (cam.eye.z - cam.center.z)};
    return {camera: {...JSON.parse(JSON.stringify(cam)), eye}, size};
  }

  const work = gd.parentElement, targetTitle = work.querySelector('.dt-title:last-child');
  let stacked = null;

  // Stacked or side by side, whichever draws the smaller of the two meshes larger, and
  // the cameras (from `cams`, the current views by default) fitted to those scenes.
  function arrangement(cams) {
    const W = gd.clientWidth, H = gd.clientHeight;
    const boxes = {false: [[0.495 * W, H], [0.495 * W, H]],
                   true: [[W, 0.49 * H], [W, 0.49 * H]]};
    const out = {};
    for (const tall of [false, true]) {
      const fits = SIDES.map((side, j) => fitted(side, cams[SCENE[side]], ...boxes[tall][j]));
      out[tall] = {size: Math.min(...fits.map(q => q.size)),
                   cameras: {'scene.camera': fits[0].camera, 'scene2.camera': fits[1].camera}};
    }
    // (a margin keeps a window near the balance from flipping to and fro)
    const tall = stacked === null ? out.true.size > out.false.size
      : stacked ? out.true.size > 0.9 * out.false.size : out.true.size > 1.1 * out.false.size;
    return {tall, cameras: out[tall].cameras};
  }

  // Fit the views to the scenes (`reset`: from the initial directions, as R does).
  function fit(reset) {
    if (!gd.clientWidth || !gd.clientHeight) return Promise.resolve();
    const cams = reset || stacked === null ? initial : {
      scene: gd._fullLayout.scene.camera, scene2: gd._fullLayout.scene2.camera};
    const {tall, cameras} = arrangement(cams);
    hover = null;
    label(null);
    targetTitle.style.top = tall ? `${gd.offsetTop + 0.51 * gd.clientHeight}px` : '';
    work.classList.toggle('dt-stacked', tall);
    const update = {...cameras};
    if (tall !== stacked) Object.assign(update, domains[tall]);
    stacked = tall;
    const r = gd.getBoundingClientRect(), L = gd._fullLayout;  // (plotly keeps fractions)
    const resize = Math.abs(r.width - L.width) > 0.5 || Math.abs(r.height - L.height) > 0.5;
    return (resize ? Plotly.Plots.resize(gd) : Promise.resolve())
      .then(() => Plotly.relayout(gd, update));
  }
  // Fits run one after another, and the page is ready (gd.dataset.ready) only once the
  // last has settled: its relayout done, two frames drawn (so that a resize its new
  // arrangement caused has been observed, and queued its own fit) and the labels placed
  // for the final views. (Two fits at once, or labels placed for a view about to be
  // fitted again, drew a mesh past its scene's edge and labels away from their points.)
  // (A scene draws a new camera some frames after its relayout, hundreds of ms later on
  // a slow machine: `onScreen` waits for the drawn view to be the layout's.)
  let fits = Promise.resolve(), queued = 0;
  const frame = () => new Promise(done => requestAnimationFrame(() => done()));
  const isDrawn = side => {
    const L = gd._fullLayout[SCENE[side]], {eye, center, up} = L.camera;
    const want = lookAt(eye, center, up), have = L._scene.glplot.cameraParams.view;
    return want.every((w, j) => Math.abs(w - have[j]) <= 1e-4 * (1 + Math.abs(w)));
  };
  const onScreen = () => new Promise(done => {
    let left = 600;  // frames (a camera plotly never draws is not waited for forever)
    const step = () => (SIDES.every(isDrawn) || !--left ? done() : requestAnimationFrame(step));
    step();
  });
  function refit(reset) {
    ++queued;
    delete gd.dataset.ready;
    fits = fits.then(() => fit(reset)).then(onScreen).then(frame).then(frame).then(() => {
      if (--queued) return;
      placeLabels();
      for (const side of SIDES) views[side] = viewOf(side);
      overlay.classList.remove('dt-moving');
      gd.dataset.ready = '1';
    });
    return fits;
  }
  let sized = null;
  new ResizeObserver(() => {
    const size = `${gd.clientWidth}x${gd.clientHeight}`;
    if (size !== sized) { sized = size; refit(false); }
  }).observe(gd);

  // ------------------------------------------------------------------------------------
  // Events

  guard();

  const onModebar = ev => ev.target.closest && ev.target.closest('.modebar');
  gd.addEventListener('mousemove', ev => {
    mouse = [ev.clientX, ev.clientY];
    if (ev.buttons) return;  // turning or moving a scene
    const side = onModebar(ev) ? null : sideAt(mouse);
    hover = side ? hit(side, mouse) : null;
    label(hover);
    heat(side ? labelAt(side, ...mouse) : null);
  });
  gd.addEventListener('mouseleave', () => { mouse = null; hover = null; label(null); heat(null); });
  gd.addEventListener('wheel', () => { hover = null; label(null); }, {passive: true});
  gd.on('plotly_relayouting', () => { hover = null; label(null); });
  for (const type of ['pointerdown', 'pointermove', 'pointerup', 'wheel', 'keydown', 'scroll']) {
    window.addEventListener(type, wake, {capture: true, passive: true});
  }
  window.addEventListener('resize', wake);
  for (const type of ['plotly_relayouting', 'plotly_relayout', 'plotly_restyle']) gd.on(type, wake);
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
    if (!side) return;
    const h = hit(side, mouse);
    const q = labelAt(side, ...mouse);
    // A label selects its pair with Shift, or when no pickable vertex is there.
    if (q && q.k >= 0 && (ev.shiftKey || !h || h.v === undefined)) {
      select(q.k === selected ? -1 : q.k);
    } else if (h && h.v !== undefined) {
      pick(h);
    } else if (h) {
      say(`${PARTS[side].names[h.blocked]} is not pickable: tick its "pick" box in Parts ` +
          '(or untick "show") to pick there', true);
    }
  }, true);

  function toggleLabels() {
    showLabels = !showLabels;
    $('labels').setAttribute('aria-pressed', String(showLabels));
    overlay.classList.toggle('off', !showLabels);
    placeLabels();
  }

  $('save').addEventListener('click', save);
  $('undo').addEventListener('click', undo);
  $('delete').addEventListener('click', () => remove(selected));
  $('mirror').addEventListener('click', ev => mirror(ev.shiftKey));
  $('skip').addEventListener('click', skip);
  $('labels').addEventListener('click', toggleLabels);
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
    else if (key === 'l' || key === 'L') toggleLabels();
    else if (key === 'n' || key === 'N') skip();
    else if (key === 'ArrowDown' || key === 'ArrowUp') {
      if (!pairs.length) return;
      const step = key === 'ArrowDown' ? 1 : -1;
      select(selected < 0 ? (step > 0 ? 0 : pairs.length - 1)
                          : (selected + step + pairs.length) % pairs.length);
      ev.preventDefault();
    } else if (key === 'r' || key === 'R') {
      refit(true);
    }
  });
  window.addEventListener('beforeunload', ev => {
    if (JSON.stringify(pairs) !== saved) { ev.preventDefault(); ev.returnValue = ''; }
  });
  partsList();
  redraw();
  sized = `${gd.clientWidth}x${gd.clientHeight}`;
  refit(true).then(wake);
});
