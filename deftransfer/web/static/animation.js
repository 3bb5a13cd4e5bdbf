// The animation page's speed box and loop switch.
//
// plotly's own Play button plays once, at the frame duration in its arguments: a new
// rate is written there; at the end of a play (not after a pause or a slider step)
// the loop starts again. PAGE.animation: {names, fps (the starting rate), max_fps}.
'use strict';

// plotly rejects the promise of an animation that a newer one interrupts (Pause, or a
// slider click while playing) with no reason, and its buttons do not catch it, so
// every such click would log "Uncaught (in promise) undefined". Those, and only
// those, are not errors.
window.addEventListener('unhandledrejection', e => {
  if (e.reason === undefined) e.preventDefault();
});

whenPlotted.push(gd => {
  const {names, fps: start, max_fps: maxFps} = PAGE.animation;
  const fps = document.getElementById('deftransfer-fps');
  const loop = document.getElementById('deftransfer-loop');
  let playing = false;
  const ms = () => {
    const f = parseFloat(fps.value);
    return 1000 / (f > 0 ? Math.min(f, maxFps) : start);
  };
  const options = from => ({frame: {duration: ms(), redraw: true}, transition: {duration: 0},
                            mode: 'immediate', fromcurrent: from});
  fps.addEventListener('change', () => {
    Plotly.relayout(gd, {'updatemenus[0].buttons[0].args[1].frame.duration': ms()});
    if (playing) Plotly.animate(gd, null, options(true)).catch(() => {});
  });
  gd.on('plotly_buttonclicked', e => { playing = e.button.label.indexOf('Play') >= 0; });
  gd.on('plotly_sliderchange', e => { if (e.interaction) playing = false; });
  gd.on('plotly_animated', () => {
    // (after plotly has finished this animation: a new one started from its
    // 'animated' event is dropped)
    if (playing && loop.checked) {
      setTimeout(() => Plotly.animate(gd, names, options(false)).catch(() => {}), 0);
    } else {
      playing = false;
    }
  });
});
