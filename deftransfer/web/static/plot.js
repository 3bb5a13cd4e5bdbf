// Every plot page: the page's data (one JSON blob, PAGE) and its plotly figure.
//
// The blob holds the plot <div>'s id (PAGE.div), the figure (PAGE.figure: data,
// layout and, for an animation, frames), plotly's config (PAGE.config) and what the
// page's own script needs. That script comes after this one and may push functions
// onto `whenPlotted`; once every script has run, the figure is drawn and each of
// them is called with the plot <div>.
'use strict';

// (the page's one <script type="application/json">)
const PAGE = JSON.parse(document.querySelector('script[type="application/json"]').textContent);
const whenPlotted = [];

document.addEventListener('DOMContentLoaded', () => {
  const gd = document.getElementById(PAGE.div);
  // Without plotly.js (not copied beside the page) say so; Plotly.newPlot then fails.
  if (!window.Plotly) document.getElementById('deftransfer-missing').hidden = false;
  Plotly.newPlot(gd, PAGE.figure.data, PAGE.figure.layout, PAGE.config)
    .then(() => (PAGE.figure.frames ? Plotly.addFrames(gd, PAGE.figure.frames) : null))
    .then(() => whenPlotted.forEach(f => f(gd)));
});
