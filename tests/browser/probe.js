// Where a page draws its meshes, worked out from each scene's camera independently of
// plotly's picking: for the browser tests (through tests/browser_util.py) and the picker
// benchmark (scripts/bench_picker.py). Loaded into a page after it has drawn; defines
// window.probe, whose `hovered` is what plotly hovers ({curve, point}; null after an
// unhover).
(() => {
  const gd = () => document.getElementById('deftransfer-plot');

  // Client-pixel x, y and depth of every vertex of trace `trace`, drawn in `scene`.
  function screen(scene, trace) {
    const sc = gd()._fullLayout[scene]._scene, cam = sc.glplot.cameraParams;
    const s = sc.dataScale, t = gd()._fullData[trace];
    const r = sc.glplot.canvas.getBoundingClientRect();
    const mul = (M, p) => [0, 1, 2, 3].map(
      i => M[i] * p[0] + M[4 + i] * p[1] + M[8 + i] * p[2] + M[12 + i] * p[3]);
    const n = t.x.length, X = new Float64Array(n), Y = new Float64Array(n);
    const Z = new Float64Array(n);
    for (let v = 0; v < n; ++v) {
      let p = [t.x[v] * s[0], t.y[v] * s[1], t.z[v] * s[2], 1];
      p = mul(cam.projection, mul(cam.view, mul(cam.model, p)));
      X[v] = r.left + (0.5 + 0.5 * p[0] / p[3]) * r.width;
      Y[v] = r.top + (0.5 - 0.5 * p[1] / p[3]) * r.height;
      Z[v] = p[2] / p[3];
    }
    return {X, Y, Z, t, rect: r};
  }

  // Where vertex v is drawn.
  function vertexXY(scene, trace, v) {
    const {X, Y} = screen(scene, trace);
    return [X[v], Y[v]];
  }

  // The box of the mesh on screen, the box of its scene's canvas, and the screen box of
  // the corners of the mesh's 3D box (the axes' box, whose ticks are drawn beside it).
  function boxes(scene, trace) {
    const {X, Y, rect: r} = screen(scene, trace);
    const sc = gd()._fullLayout[scene]._scene, cam = sc.glplot.cameraParams;
    const s = sc.dataScale, t = gd()._fullData[trace];
    const M = [0, 1, 2].map(d => [t.x, t.y, t.z][d]);
    const lo = M.map(a => Math.min(...a)), hi = M.map(a => Math.max(...a));
    const mul = (A, p) => [0, 1, 2, 3].map(
      i => A[i] * p[0] + A[4 + i] * p[1] + A[8 + i] * p[2] + A[12 + i] * p[3]);
    const cx = [], cy = [];
    for (let c = 0; c < 8; ++c) {
      const q = [0, 1, 2].map(d => ((c >> d) & 1 ? hi[d] : lo[d]) * s[d]);
      const p = mul(cam.projection, mul(cam.view, mul(cam.model, [...q, 1])));
      cx.push(r.left + (0.5 + 0.5 * p[0] / p[3]) * r.width);
      cy.push(r.top + (0.5 - 0.5 * p[1] / p[3]) * r.height);
    }
    return {mesh: [Math.min(...X), Math.min(...Y), Math.max(...X), Math.max(...Y)],
            scene: [r.left, r.top, r.right, r.bottom],
            axes: [Math.min(...cx), Math.min(...cy), Math.max(...cx), Math.max(...cy)]};
  }

  // Up to `count` screen points inside triangles (weights 0.6 / 0.25 / 0.15 of the
  // corners, so the nearest corner is clear), in a seeded random order of triangles.
  // Options: minArea (twice the triangle's area on screen, pixels), frontFacing (only
  // triangles wound to face the camera), margin (pixels from the canvas's edges), onTop
  // (the point is not under another element), tries (per point asked).
  function samples(scene, trace, count, seed, options = {}) {
    const {minArea = 60, frontFacing = false, margin = 5, onTop = false,
           tries = 50} = options;
    const {X, Y, t, rect: r} = screen(scene, trace);
    let state = seed;
    const rand = () => (state = (state * 1103515245 + 12345) % 2147483648) / 2147483648;
    const out = [];
    for (let k = 0; out.length < count && k < tries * count; ++k) {
      const f = Math.floor(rand() * t.i.length);
      const [a, b, c] = [t.i[f], t.j[f], t.k[f]];
      const area = (X[b] - X[a]) * (Y[c] - Y[a]) - (Y[b] - Y[a]) * (X[c] - X[a]);
      if (frontFacing ? area > -minArea : Math.abs(area) < minArea) continue;
      const x = 0.6 * X[a] + 0.25 * X[b] + 0.15 * X[c];
      const y = 0.6 * Y[a] + 0.25 * Y[b] + 0.15 * Y[c];
      if (x < r.left + margin || x > r.right - margin || y < r.top + margin
          || y > r.bottom - margin) continue;
      if (onTop) {
        const hit = document.elementFromPoint(x, y);
        if (!hit || hit.tagName !== 'rect' && hit.tagName !== 'CANVAS') continue;
      }
      out.push([x, y]);
    }
    return out;
  }

  // For a cursor position: the front-most triangle under it (the smallest depth among
  // the triangles that contain it on screen) and that triangle's corner nearest the
  // cursor; with how far the cursor is from the triangle's edges (margin), how clear
  // the nearest corner is (cornerGap) and the front-most triangle (depthGap), so that
  // ambiguous positions can be skipped. (`drawn`: screen(scene, trace), when the caller
  // has it already.)
  function frontCorner(scene, trace, cx, cy, drawn = screen(scene, trace)) {
    const {X, Y, Z, t} = drawn;
    let best = null, second = Infinity;
    for (let f = 0; f < t.i.length; ++f) {
      const c = [t.i[f], t.j[f], t.k[f]];
      const [a, b, d] = c;
      const det = (Y[b] - Y[d]) * (X[a] - X[d]) + (X[d] - X[b]) * (Y[a] - Y[d]);
      if (Math.abs(det) < 1e-9) continue;
      const w0 = ((Y[b] - Y[d]) * (cx - X[d]) + (X[d] - X[b]) * (cy - Y[d])) / det;
      const w1 = ((Y[d] - Y[a]) * (cx - X[d]) + (X[a] - X[d]) * (cy - Y[d])) / det;
      const w = [w0, w1, 1 - w0 - w1];
      if (Math.min(...w) < 0) continue;
      const depth = w[0] * Z[a] + w[1] * Z[b] + w[2] * Z[d];
      let margin = Infinity;
      for (let e = 0; e < 3; ++e) {
        const p = c[e], q = c[(e + 1) % 3];
        const len = Math.hypot(X[q] - X[p], Y[q] - Y[p]);
        margin = Math.min(margin,
          Math.abs((X[q] - X[p]) * (Y[p] - cy) - (X[p] - cx) * (Y[q] - Y[p])) / len);
      }
      const dist = c.map(v => Math.hypot(X[v] - cx, Y[v] - cy));
      const order = [0, 1, 2].sort((u, v) => dist[u] - dist[v]);
      const cand = {face: f, vertex: c[order[0]], depth, margin,
                    cornerGap: dist[order[1]] - dist[order[0]]};
      if (!best || depth < best.depth) {
        if (best) second = best.depth;
        best = cand;
      } else second = Math.min(second, depth);
    }
    if (best) best.depthGap = second - best.depth;
    return best;
  }

  window.probe = {screen, vertexXY, boxes, samples, frontCorner, hovered: null};
  gd().on('plotly_hover', e => {
    window.probe.hovered = {curve: e.points[0].curveNumber, point: e.points[0].pointNumber};
  });
  gd().on('plotly_unhover', () => { window.probe.hovered = null; });
})();
