// Chart helpers shared by every page that draws (plots.js and the feature pages' own modules).
//
//  loadPlotly()          plotly.js on demand: only pages that draw load it (the 1.2 MB "basic" bundle)
//  chartFigure(o)        <figure> with the plot <div> and a text alternative (figcaption, for screen readers)
//  baseLayout, chainageAxis, yAxis, PLOT_CONFIG, FONT   the common look; km+m ticks on chainage axes
//  plotText(s)           escape server text for plotly's HTML-ish labels
//  unitText(u)           "mm^2/(cycle/m)" -> "mm²/(cycle/m)"
//  spreadPositions(...)  push label positions apart so that no two overlap
//  marginLabels(...)     labels in the right margin of a subplot at given y values, never over the data
//  relayoutRange(ev)     the x range of a plotly_relayout event

import { el } from './dom.js';
import { chainage, chainageTicks } from './format.js';

// plotly.js's "basic" partial bundle (trace types bar, pie and scatter; frontend/vendor/vendor.json): every
// chart here is a `scatter` trace. A trace type outside the bundle is not drawn at all (the test
// tests/browser/test_charts_bundle.py fails on one): use another type or change the bundle.
export const PLOTLY_SRC = '/static/vendor/plotly-basic-4.1.1.min.js';
let plotlyPromise = null;

/** Load plotly.js once (classic script, it sets window.Plotly). */
export function loadPlotly() {
  if (window.Plotly) return Promise.resolve(window.Plotly);
  if (!plotlyPromise) {
    plotlyPromise = new Promise((resolve, reject) => {
      const s = document.createElement('script');
      s.src = PLOTLY_SRC;
      s.async = true;
      s.onload = () => resolve(window.Plotly);
      s.onerror = () => {
        plotlyPromise = null;
        s.remove();
        reject(new Error(`the chart library could not be loaded (${PLOTLY_SRC}); reload the page`));
      };
      document.head.appendChild(s);
    });
  }
  return plotlyPromise;
}

/**
 * Escape a server string for plotly's text fields. Plotly renders a small HTML subset (<b>, <br>,
 * <a href>) in hover texts and annotations; names from line definitions must show as typed.
 */
export function plotText(s) {
  return String(s ?? '').replace(/&/g, '&amp;').replace(/</g, '&lt;').replace(/>/g, '&gt;').replace(/"/g, '&quot;');
}

/** Typeset a unit string from the API: powers as superscripts ("mm^2/(cycle/m)" -> "mm²/(cycle/m)"). */
export function unitText(unit) {
  const sup = { '-': '⁻', 0: '⁰', 1: '¹', 2: '²', 3: '³', 4: '⁴', 5: '⁵', 6: '⁶', 7: '⁷', 8: '⁸', 9: '⁹' };
  return String(unit ?? '').replace(/\^\(?(-?\d+)\)?/g, (_, p) => [...p].map((c) => sup[c]).join(''));
}

export const PLOT_CONFIG = {
  responsive: true,
  displaylogo: false,
  // Plotly's own camera button saves the chart as PNG.
  toImageButtonOptions: { format: 'png', scale: 2 },
  modeBarButtonsToRemove: ['select2d', 'lasso2d', 'autoScale2d'],
};

export const FONT = { family: 'system-ui, -apple-system, Segoe UI, Roboto, DejaVu Sans, sans-serif', size: 11, color: '#1d2330' };

/** Right margin (px) that holds tolerance / class labels outside the plotting area. */
export const LABEL_MARGIN_PX = 132;

export function baseLayout(extra) {
  return {
    font: FONT,
    margin: { l: 62, r: 14, t: 26, b: 40 },
    paper_bgcolor: '#ffffff',
    plot_bgcolor: '#ffffff',
    showlegend: true,
    legend: { orientation: 'h', x: 0, y: 1.0, yanchor: 'bottom', font: { size: 11 } },
    hovermode: 'closest',
    dragmode: 'zoom',
    ...extra,
  };
}

/** x-axis layout for chainage [lo, hi] m with km+m ticks; `title` defaults to "chainage (km+m)". */
export function chainageAxis(lo, hi, extra = {}) {
  const w = hi - lo;
  // Ticks cover a few widths either side so that panning does not show an empty axis before the refetch.
  const ticks = chainageTicks(lo - 2 * w, hi + 2 * w, 8 * 5);
  return {
    range: [lo, hi],
    tickmode: 'array',
    tickvals: ticks.tickvals,
    ticktext: ticks.ticktext,
    showgrid: true,
    gridcolor: '#eceef1',
    zeroline: false,
    title: { text: 'chainage (km+m)', font: { size: 11 }, standoff: 4 },
    ...extra,
  };
}

export function yAxis(title, domain, extra = {}) {
  return {
    domain,
    title: { text: title, font: { size: 11 } },
    fixedrange: true, // zoom is along chainage only; the y range follows the data of the window
    zeroline: true,
    zerolinecolor: '#c3c9d2',
    gridcolor: '#eceef1',
    ...extra,
  };
}

/** Read a new x range from a plotly_relayout event: [lo, hi], "auto" or null. */
export function relayoutRange(ev) {
  if (!ev) return null;
  if (ev['xaxis.autorange'] === true) return 'auto';
  if ('xaxis.range[0]' in ev && 'xaxis.range[1]' in ev) return [Number(ev['xaxis.range[0]']), Number(ev['xaxis.range[1]'])];
  if (Array.isArray(ev['xaxis.range'])) return [Number(ev['xaxis.range'][0]), Number(ev['xaxis.range'][1])];
  return null;
}

/** km+m texts of an array of chainages (hover labels). */
export function chainageText(xs) {
  return xs.map((x) => (x === null ? '' : chainage(x)));
}

/**
 * Move positions apart so that neighbours are at least `minGap` apart, as little as possible,
 * keeping their order and staying inside [lo, hi] when there is room.
 * @param {number[]} pos positions (any order), e.g. label centres in px
 * @returns {number[]} new positions, same order as `pos`
 */
export function spreadPositions(pos, minGap, lo = -Infinity, hi = Infinity) {
  const idx = pos.map((p, i) => i).sort((a, b) => pos[a] - pos[b]);
  const out = pos.slice();
  // Forward pass pushes up, backward pass pulls back under the upper bound; then once more forward.
  for (let k = 0; k < idx.length; k += 1) {
    const prev = k ? out[idx[k - 1]] + minGap : lo;
    out[idx[k]] = Math.max(out[idx[k]], prev);
  }
  for (let k = idx.length - 1; k >= 0; k -= 1) {
    const next = k < idx.length - 1 ? out[idx[k + 1]] - minGap : hi;
    out[idx[k]] = Math.min(out[idx[k]], next);
  }
  for (let k = 1; k < idx.length; k += 1) out[idx[k]] = Math.max(out[idx[k]], out[idx[k - 1]] + minGap);
  return out;
}

/**
 * Labels in the right margin next to a subplot, at data values `items[].y` of the y axis `yref`,
 * shifted apart (yshift) so that none overlaps another. The subplot's y range must be known:
 * pass `range` [lo, hi] (data units; log10 units for log axes) and the subplot height in px.
 * @param {Array<{y:number, text:string, color?:string}>} items
 * @param {object} o {xref ('paper' or 'x2 domain'...), x (paper x of the subplot's right edge), yref, range, heightPx}
 */
export function marginLabels(items, o) {
  const { range, heightPx } = o;
  const toPx = (y) => ((y - range[0]) / (range[1] - range[0])) * heightPx;
  const inRange = items.filter((it) => Number.isFinite(it.y) && it.y >= range[0] && it.y <= range[1]);
  const px = inRange.map((it) => toPx(it.y));
  const moved = spreadPositions(px, o.minGapPx || 15, 4, heightPx - 4);
  return inRange.map((it, i) => ({
    xref: o.xref || 'paper', x: o.x ?? 1, xanchor: 'left', xshift: 4, yref: o.yref, y: it.y, yanchor: 'middle',
    yshift: moved[i] - px[i], showarrow: false, text: it.text, font: { size: 10, color: it.color || '#5d6675' },
    captureevents: false,
  }));
}

/**
 * A chart in a <figure>: the plot <div> and a figcaption holding its text alternative (visually
 * hidden; screen readers read it, and it is kept up to date with `setCaption`). The plot itself stays
 * reachable (plotly's mode bar buttons are focusable).
 * @param {object} o {id, cls ('plot plot-versine'), label (what the chart shows, for the figure's name)}
 * @returns {{figure: HTMLElement, plot: HTMLElement, caption: HTMLElement}}
 */
export function chartFigure(o) {
  const caption = el('figcaption', { class: 'sr-only', id: `${o.id}-caption` }, o.label || '');
  const plot = el('div', { class: o.cls || 'plot', id: o.id });
  const figure = el('figure', { class: 'chart', 'aria-labelledby': caption.id, dataset: { chart: o.id } }, plot, caption);
  return { figure, plot, caption };
}

/** Replace the text alternative of a chart made by chartFigure (plot element or its id). */
export function setCaption(plotOrId, text) {
  const id = typeof plotOrId === 'string' ? plotOrId : plotOrId.id;
  const cap = document.getElementById(`${id}-caption`);
  if (cap) cap.textContent = text;
}

/** The largest |value| of a series and where it is: {value, at} (nulls ignored), or null. */
export function peakOf(xs, ys) {
  let best = null;
  for (let i = 0; i < ys.length; i += 1) {
    const v = ys[i];
    if (v === null || v === undefined || !Number.isFinite(v)) continue;
    if (!best || Math.abs(v) > Math.abs(best.value)) best = { value: v, at: xs[i] };
  }
  return best;
}
