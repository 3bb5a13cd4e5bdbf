// The blendshapes page: a weight slider per shape mixes the shapes on the target.
//
// PAGE.shapes: {n (vertices), names, base and delta ({dtype: 'f4', bdata: base64}: the
// neutral target's plot positions, then each shape's difference to it, shape after shape),
// paragraphs (the summary), links ([label, href] pairs)}. The mesh drawn is
// base + sum_k w_k delta_k, redrawn once per animation frame while sliders move.
'use strict';

(function () {
  const S = PAGE.shapes;
  const $ = id => document.getElementById(id);

  function floats(b64) {
    const s = atob(b64), u = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) u[i] = s.charCodeAt(i);
    return new Float32Array(u.buffer);
  }

  // The panel is built before the figure is drawn, so plotly sizes it beside it.
  S.names.forEach((name, k) => {
    const cell = document.createElement('label');
    cell.className = 'dt-cell';
    const title = document.createElement('span');
    title.className = 'dt-name';
    title.textContent = name;
    const input = document.createElement('input');
    Object.assign(input, {className: 'dt-shape', type: 'range', min: 0, max: 100, value: 0});
    input.dataset.k = k;
    input.setAttribute('aria-label', name);
    const value = document.createElement('span');
    value.className = 'dt-val';
    value.id = 'dt-w' + k;
    value.textContent = '0.00';
    cell.append(title, input, value);
    $('dt-grid').appendChild(cell);
  });
  for (const text of S.paragraphs) {
    const p = document.createElement('p');
    p.textContent = text;
    $('dt-summary').appendChild(p);
  }
  for (const [label, href] of S.links) {
    const li = document.createElement('li'), a = document.createElement('a');
    a.href = href;
    a.textContent = label;
    li.appendChild(a);
    $('dt-links').appendChild(li);
  }

  whenPlotted.push(gd => {
    const n = S.n, base = floats(S.base.bdata), delta = floats(S.delta.bdata);
    const cur = Float64Array.from(base), weight = new Float64Array(S.names.length);
    let pending = false;
    function draw() {
      pending = false;
      const x = new Float32Array(n), y = new Float32Array(n), z = new Float32Array(n);
      for (let i = 0; i < n; i++) { x[i] = cur[3 * i]; y[i] = cur[3 * i + 1]; z[i] = cur[3 * i + 2]; }
      Plotly.restyle(gd, {x: [x], y: [y], z: [z]}, [0]);
    }
    function set(k, w) {
      const d = w - weight[k], o = 3 * n * k;
      weight[k] = w;
      for (let i = 0; i < 3 * n; i++) cur[i] += d * delta[o + i];
      $('dt-w' + k).textContent = w.toFixed(2);
      if (!pending) { pending = true; requestAnimationFrame(draw); }
    }
    const sliders = document.querySelectorAll('input.dt-shape');
    sliders.forEach(el => el.addEventListener('input', () => set(+el.dataset.k, el.value / 100)));
    $('dt-reset').addEventListener('click', () => {
      sliders.forEach(el => { el.value = 0; set(+el.dataset.k, 0); });
    });
  });
})();
