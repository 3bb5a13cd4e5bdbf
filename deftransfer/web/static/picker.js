// The marker picker (deftransfer markers): click pairs of vertices on two meshes.
//
// PAGE.picker: {markers (the pairs to start from), mirror ({source, target}: the
// vertex each vertex mirrors to, or null), n (vertex counts), header (of the saved
// file), colors}. Traces: 0, 1 the source and target meshes (in
// scenes 'scene' and 'scene2'), 2, 3 their marker points.
'use strict';

(function () {
  const $ = id => document.getElementById(id);
  const P = PAGE.picker;
  if (P.mirror) $('mirror').disabled = false;
  else $('mirror').title = 'no plane of mirror symmetry found on both meshes';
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

  {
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
  }
});
