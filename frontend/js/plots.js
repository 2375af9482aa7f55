// Plotly charts of the dashboard. Plotly is loaded as a classic script (/static/vendor/plotly.min.js)
// and used through window.Plotly.
//
// Chainage axes carry km+m tick labels computed here (plotly's number formats cannot express km+m);
// they are recomputed whenever the visible range changes.

import { chainage, chainageTicks } from './format.js';
import { color, COLORS, severity } from './levels.js';

const P = () => window.Plotly;

/**
 * Escape a server string for plotly's text fields. Plotly renders a small HTML subset (<b>, <br>,
 * <a href>) in hover texts and annotations; names from line definitions must show as typed.
 */
export function plotText(s) {
  return String(s ?? '').replace(/&/g, '&amp;').replace(/</g, '&lt;').replace(/>/g, '&gt;').replace(/"/g, '&quot;');
}

export const PLOT_CONFIG = {
  responsive: true,
  displaylogo: false,
  // Plotly's own camera button saves the chart as PNG (issue 6, item 6).
  toImageButtonOptions: { format: 'png', scale: 2 },
  modeBarButtonsToRemove: ['select2d', 'lasso2d', 'autoScale2d'],
};

const RUN_COLOR = '#1f5fa8';
const RUN_FILL = 'rgba(31,95,168,0.18)';
const LAT_COLOR = '#6a3fa0';
const LAT_FILL = 'rgba(106,63,160,0.18)';
export const REF_COLOR = '#e8710a';
// The reference is drawn first (under the run), slightly wider, so that both stay visible where they agree.
const REF_STYLE = { name: 'reference (recording car)', colour: REF_COLOR, fill: 'rgba(232,113,10,0.15)', legendgroup: 'ref', role: 'reference', width: 2.2, opacity: 0.75 };
const SPEED_COLOR = '#3d7f5c';
const FONT = { family: 'system-ui, -apple-system, Segoe UI, Roboto, DejaVu Sans, sans-serif', size: 11, color: '#1d2330' };

function baseLayout(extra) {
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

/** x-axis layout for chainage [lo, hi] m with km+m ticks. */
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

function yAxis(title, domain, extra = {}) {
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

function chainageText(xs) {
  return xs.map((x) => (x === null ? '' : chainage(x)));
}

/**
 * Traces of one channel from a profile response: min/max envelope (when downsampled), value line.
 * @param {object} resp profile response (docs/api.md)
 * @param {string} channel "vertical" | "lateral"
 * @param {object} o {yaxis, name, colour, fill, legendgroup, quantity}
 */
function channelTraces(resp, channel, o) {
  const ch = resp && resp.channels && resp.channels[channel];
  if (!ch) return [];
  const x = resp.distance_m;
  const text = chainageText(x);
  const traces = [];
  if (Array.isArray(ch.min) && Array.isArray(ch.max)) {
    traces.push({
      x, y: ch.min, yaxis: o.yaxis, type: 'scattergl', mode: 'lines', line: { width: 0, color: o.colour },
      hoverinfo: 'skip', showlegend: false, legendgroup: o.legendgroup, name: `${o.name} min`,
    });
    traces.push({
      x, y: ch.max, yaxis: o.yaxis, type: 'scattergl', mode: 'lines', line: { width: 0, color: o.colour },
      fill: 'tonexty', fillcolor: o.fill, hoverinfo: 'skip', showlegend: false, legendgroup: o.legendgroup,
      name: `${o.name} min–max`,
    });
  }
  traces.push({
    x, y: ch.value, yaxis: o.yaxis, type: 'scattergl', mode: 'lines', line: { width: o.width || 1.3, color: o.colour, dash: o.dash || 'solid' },
    opacity: o.opacity || 1,
    name: o.name, legendgroup: o.legendgroup, showlegend: o.showlegend !== false, text,
    hovertemplate: `%{text}<br>${o.quantity} %{y:.2f} mm<extra>${o.name}</extra>`,
    meta: { role: o.role || 'run', channel },
  });
  return traces;
}

/** Tolerance band shapes for one subplot (`yref`) from thresholds [{level, threshold_mm}]. */
function toleranceShapes(thresholds, yref, x0, x1, order) {
  const sorted = [...thresholds].sort((a, b) => a.threshold_mm - b.threshold_mm);
  const shapes = [];
  sorted.forEach((t, i) => {
    const c = color(t.level, order);
    const next = sorted[i + 1];
    if (next && next.threshold_mm > t.threshold_mm) {
      for (const s of [1, -1]) {
        shapes.push({
          type: 'rect', xref: 'x', yref, x0, x1, y0: s * t.threshold_mm, y1: s * next.threshold_mm,
          fillcolor: c, opacity: 0.10, line: { width: 0 }, layer: 'below',
        });
      }
    }
    for (const s of [1, -1]) {
      shapes.push({
        type: 'line', xref: 'x', yref, x0, x1, y0: s * t.threshold_mm, y1: s * t.threshold_mm,
        line: { color: c, width: 1, dash: 'dash' }, layer: 'below',
      });
    }
  });
  return shapes;
}

function toleranceLabels(thresholds, yref, order) {
  // Staggered along x so that close levels do not print over each other.
  const sorted = [...thresholds].sort((a, b) => a.threshold_mm - b.threshold_mm);
  return sorted.map((t, i) => ({
    xref: 'paper', x: 1 - 0.11 * i, xanchor: 'right', yref, y: t.threshold_mm, yanchor: 'bottom', showarrow: false,
    text: `${plotText(t.level)} ±${t.threshold_mm} mm`, font: { size: 9, color: color(t.level, order) },
  }));
}

function exceedanceTrace(list, channel, yaxis, order) {
  const items = list.filter((e) => e.channel === channel);
  return {
    x: items.map((e) => e.peak_m), y: items.map((e) => e.peak_mm), yaxis, type: 'scatter', mode: 'markers',
    marker: { size: 10, symbol: 'diamond', color: items.map((e) => color(e.level, order)), line: { color: '#1d2330', width: 1 } },
    name: 'exceedances', legendgroup: 'exc', showlegend: channel === 'vertical' && items.length > 0,
    text: items.map((e) => `${plotText(e.level)} (${plotText(e.kind)}) at ${chainage(e.peak_m)}<br>peak ${e.peak_mm.toFixed(1)} mm, `
      + `threshold ±${e.threshold_mm} mm, length ${e.length_m.toFixed(1)} m`),
    hovertemplate: '%{text}<extra>exceedance</extra>',
    meta: { role: 'exceedance', channel },
  };
}

function isVersineKind(kind) {
  return /versine/i.test(kind || '');
}

/**
 * Linked versine + profile charts along chainage with zoom-driven refetch.
 *
 * Zooming (box zoom, pan, double-click reset) on either chart sets the same chainage window on both
 * and fetches that window again from the API with `from_m`, `to_m`, `max_points` (so a long line stays
 * responsive and zooming in shows full 0.25 m detail).
 */
export class ChainageViewer {
  /**
   * @param {object} o
   * @param {HTMLElement} o.versineEl chart for the 10 m chord versines (tolerance bands, exceedances)
   * @param {HTMLElement} o.profileEl chart for the profiles and speed
   * @param {HTMLElement} [o.statusEl] text line describing the window
   * @param {(kind:string, params:object)=>Promise<object>} o.fetchRun profile endpoint of the run
   * @param {((kind:string, params:object)=>Promise<object>)|null} [o.fetchRef] reference profile, or null
   * @param {number[]|null} [o.extent] [lo, hi] m; null = the run's full range from the first response
   * @param {Array} [o.tolerances] flattened tolerance list [{channel, kind, level, threshold_mm}]
   * @param {string[]} [o.order] level names least to most severe
   * @param {Array} [o.exceedances]
   */
  constructor(o) {
    Object.assign(this, { fetchRef: null, extent: null, tolerances: [], order: [], exceedances: [], statusEl: null }, o);
    this.seq = 0;
    this.syncing = false;
    this.timer = null;
    this.range = null;
    this.data = null;
  }

  /** First draw over the full extent. */
  async load() {
    await this.show(this.extent ? this.extent[0] : null, this.extent ? this.extent[1] : null);
    for (const fig of [this.versineEl, this.profileEl]) {
      fig.on('plotly_relayout', (ev) => this.onRelayout(ev));
    }
  }

  onRelayout(ev) {
    if (this.syncing) return;
    const r = relayoutRange(ev);
    if (!r) return;
    clearTimeout(this.timer);
    const [lo, hi] = r === 'auto' ? this.extent : r;
    // Move the other chart at once; fetch detail when the user stops zooming.
    this.sync(lo, hi);
    this.timer = setTimeout(() => this.show(lo, hi).catch((err) => this.fail(err)), 180);
  }

  /** A window could not be fetched (network, session expired...): say so under the charts. */
  fail(err) {
    if (!this.statusEl) return;
    this.statusEl.textContent = `Could not load this window: ${err.message}`;
    this.statusEl.dataset.error = '1';
  }

  sync(lo, hi) {
    this.syncing = true;
    const upd = { 'xaxis.range': [lo, hi] };
    Promise.all([this.versineEl, this.profileEl].map((f) => P().relayout(f, upd)))
      .finally(() => { this.syncing = false; });
  }

  /** Show chainage window [lo, hi] (m): fetch and redraw both charts. */
  async zoomTo(lo, hi) {
    this.sync(lo, hi);
    await this.show(lo, hi).catch((err) => this.fail(err));
  }

  maxPoints() {
    const w = this.versineEl.clientWidth || 1000;
    return Math.max(500, Math.min(4000, Math.round(w * 1.5)));
  }

  async show(lo, hi) {
    const seq = ++this.seq;
    const params = { channel: 'both', max_points: this.maxPoints() };
    if (lo !== null && hi !== null && this.extent) {
      const pad = 0.1 * (hi - lo);
      params.from_m = Math.max(this.extent[0], lo - pad);
      params.to_m = Math.min(this.extent[1], hi + pad);
    }
    const wantRef = !!this.fetchRef;
    const [ver, pro, refVer, refPro] = await Promise.all([
      this.fetchRun('versine', params),
      this.fetchRun('profile', params),
      wantRef ? this.fetchRef('versine', params).catch(() => null) : null,
      wantRef ? this.fetchRef('profile', params).catch(() => null) : null,
    ]);
    if (seq !== this.seq) return; // a newer window was requested meanwhile
    if (!this.extent) this.extent = [ver.from_m, ver.to_m];
    if (lo === null || hi === null) [lo, hi] = this.extent;
    this.range = [lo, hi];
    this.data = { ver, pro, refVer, refPro };
    this.syncing = true;
    try {
      await Promise.all([this.drawVersine(lo, hi), this.drawProfile(lo, hi)]);
    } finally {
      this.syncing = false;
    }
    this.describe(ver);
  }

  describe(resp) {
    if (!this.statusEl) return;
    const n = resp.distance_m ? resp.distance_m.length : 0;
    const grid = resp.grid_m ? `${resp.grid_m} m` : '?';
    this.statusEl.textContent = `Window ${chainage(this.range[0])} – ${chainage(this.range[1])} · ${n} points`
      + (resp.downsampled ? ` (downsampled; min–max envelope shaded; zoom in for the ${grid} detail)` : ` at ${grid} spacing (full detail)`);
    this.statusEl.dataset.downsampled = String(!!resp.downsampled);
    delete this.statusEl.dataset.error;
    this.statusEl.dataset.from = String(this.range[0]);
    this.statusEl.dataset.to = String(this.range[1]);
  }

  thresholdsFor(channel) {
    const dedupe = (rows) => [...new Map(rows.map((t) => [`${t.level}|${t.threshold_mm}`, t])).values()];
    let list = dedupe(this.tolerances.filter((t) => t.channel === channel && isVersineKind(t.kind)));
    if (!list.length) {
      // No usable table: fall back to the levels the exceedances were judged against.
      const seen = new Map();
      for (const e of this.exceedances) {
        if (e.channel === channel && isVersineKind(e.kind)) seen.set(`${e.level}|${e.threshold_mm}`, { level: e.level, threshold_mm: e.threshold_mm });
      }
      list = [...seen.values()];
    }
    return list;
  }

  drawVersine(lo, hi) {
    const { ver, refVer } = this.data;
    const exc = this.exceedances.filter((e) => isVersineKind(e.kind));
    const traces = [
      ...(refVer ? channelTraces(refVer, 'vertical', { yaxis: 'y', ...REF_STYLE, quantity: 'reference versine' }) : []),
      ...channelTraces(ver, 'vertical', { yaxis: 'y', name: 'vertical versine', colour: RUN_COLOR, fill: RUN_FILL, legendgroup: 'v', quantity: 'vertical versine' }),
      exceedanceTrace(exc, 'vertical', 'y', this.order),
      ...(refVer ? channelTraces(refVer, 'lateral', { yaxis: 'y2', ...REF_STYLE, quantity: 'reference versine', showlegend: false }) : []),
      ...channelTraces(ver, 'lateral', { yaxis: 'y2', name: 'lateral versine', colour: LAT_COLOR, fill: LAT_FILL, legendgroup: 'l', quantity: 'lateral versine' }),
      exceedanceTrace(exc, 'lateral', 'y2', this.order),
    ];
    const [x0, x1] = this.extent;
    const tv = this.thresholdsFor('vertical');
    const tl = this.thresholdsFor('lateral');
    const layout = baseLayout({
      xaxis: chainageAxis(lo, hi, { anchor: 'y2' }),
      yaxis: yAxis('vertical versine (mm)', [0.54, 1]),
      yaxis2: yAxis('lateral versine (mm)', [0, 0.46]),
      shapes: [...toleranceShapes(tv, 'y', x0, x1, this.order), ...toleranceShapes(tl, 'y2', x0, x1, this.order)],
      annotations: [...toleranceLabels(tv, 'y', this.order), ...toleranceLabels(tl, 'y2', this.order)],
    });
    return P().react(this.versineEl, traces, layout, PLOT_CONFIG);
  }

  drawProfile(lo, hi) {
    const { pro, refPro } = this.data;
    const traces = [
      ...(refPro ? channelTraces(refPro, 'vertical', { yaxis: 'y', ...REF_STYLE, quantity: 'reference' }) : []),
      ...channelTraces(pro, 'vertical', { yaxis: 'y', name: 'vertical profile', colour: RUN_COLOR, fill: RUN_FILL, legendgroup: 'v', quantity: 'vertical' }),
      ...(refPro ? channelTraces(refPro, 'lateral', { yaxis: 'y2', ...REF_STYLE, quantity: 'reference', showlegend: false }) : []),
      ...channelTraces(pro, 'lateral', { yaxis: 'y2', name: 'lateral profile', colour: LAT_COLOR, fill: LAT_FILL, legendgroup: 'l', quantity: 'lateral' }),
    ];
    if (Array.isArray(pro.speed_kmh)) {
      traces.push({
        x: pro.distance_m, y: pro.speed_kmh, yaxis: 'y3', type: 'scattergl', mode: 'lines', line: { width: 1.3, color: SPEED_COLOR },
        name: 'speed', text: chainageText(pro.distance_m), hovertemplate: '%{text}<br>speed %{y:.0f} km/h<extra></extra>',
        meta: { role: 'speed' },
      });
    }
    // Non-versine exceedances (e.g. 200 m SD) are stretches: shade them on the profile rows.
    const shapes = this.exceedances.filter((e) => !isVersineKind(e.kind)).map((e) => ({
      type: 'rect', xref: 'x', yref: e.channel === 'lateral' ? 'y2 domain' : 'y domain', x0: e.start_m, x1: e.end_m, y0: 0, y1: 1,
      fillcolor: color(e.level, this.order), opacity: 0.15, line: { width: 0 }, layer: 'below',
    }));
    const layout = baseLayout({
      xaxis: chainageAxis(lo, hi, { anchor: 'y3' }),
      yaxis: yAxis('vertical (mm)', [0.62, 1]),
      yaxis2: yAxis('lateral (mm)', [0.27, 0.58]),
      yaxis3: yAxis('speed (km/h)', [0, 0.2], { rangemode: 'tozero', zeroline: false }),
      shapes,
    });
    return P().react(this.profileEl, traces, layout, PLOT_CONFIG);
  }
}

/**
 * PSD of both channels on log-log axes against the FRA class curves 1–6 (grey).
 * @param {HTMLElement} node
 * @param {object} psd {vertical:{freq_cpm, psd, unit, fra_class, class_curves, convention}, lateral:{...}}
 */
export function renderPsd(node, psd) {
  const traces = [];
  const annotations = [];
  const channels = [['vertical', 'x', 'y', RUN_COLOR], ['lateral', 'x2', 'y2', LAT_COLOR]];
  let unit = 'mm²/(cycle/m)';
  for (const [ch, xa, ya, col] of channels) {
    const d = psd && psd[ch];
    const xDomainMid = xa === 'x' ? 0.22 : 0.78;
    if (!d || !Array.isArray(d.freq_cpm) || !d.freq_cpm.length) {
      annotations.push({ xref: 'paper', yref: 'paper', x: xDomainMid, y: 0.5, showarrow: false, text: `${ch}: no PSD` });
      continue;
    }
    if (d.psd_unit || d.unit) unit = d.psd_unit || d.unit;
    const f = d.freq_cpm;
    const wavelength = f.map((v) => (v > 0 ? 1 / v : null));
    const curves = d.class_curves || {};
    for (const cls of Object.keys(curves).sort()) {
      const assigned = String(d.fra_class) === String(cls);
      traces.push({
        x: f, y: curves[cls], xaxis: xa, yaxis: ya, type: 'scatter', mode: 'lines',
        line: { color: assigned ? '#5d6675' : '#b8bec8', width: assigned ? 1.8 : 1, dash: assigned ? 'solid' : 'dot' },
        name: `FRA class ${cls}`, showlegend: false, customdata: wavelength,
        hovertemplate: `FRA class ${cls}<br>%{x:.3g} cycle/m (λ %{customdata:.1f} m)<br>%{y:.3g}<extra></extra>`,
        meta: { role: 'fra', cls },
      });
      // Label each class curve at its low-frequency end (just inside the axis: plotly drops
      // annotations that fall outside the range, even by a rounding error).
      const y0 = curves[cls].find((v) => v !== null && v > 0);
      const xLab = Math.log10(f[0]) + 0.01 * (Math.log10(f[f.length - 1]) - Math.log10(f[0]));
      if (y0) annotations.push({ xref: xa, yref: ya, x: xLab, y: Math.log10(y0), text: cls, showarrow: false, xanchor: 'left', yanchor: 'bottom', font: { size: 9, color: assigned ? '#1d2330' : '#7a828f' } });
    }
    traces.push({
      x: f, y: d.psd, xaxis: xa, yaxis: ya, type: 'scatter', mode: 'lines', line: { color: col, width: 2.2 },
      name: `${ch} (measured)`, customdata: wavelength,
      hovertemplate: `${ch}<br>%{x:.3g} cycle/m (λ %{customdata:.1f} m)<br>%{y:.3g} ${unit}<extra></extra>`,
      meta: { role: 'measured', channel: ch },
    });
    const cls = d.fra_class === null || d.fra_class === undefined ? 'none' : `FRA class ${d.fra_class}`;
    annotations.push({ xref: 'paper', yref: 'paper', x: xDomainMid, y: 1.0, yanchor: 'bottom', showarrow: false,
      text: `<b>${ch[0].toUpperCase()}${ch.slice(1)}</b> – assigned ${cls}`, font: { size: 12 } });
  }
  const axis = (domain, title) => ({ type: 'log', domain, title: { text: title, font: { size: 11 } }, gridcolor: '#eceef1', exponentformat: 'power', dtick: 1 });
  // Frequency ticks labelled with their wavelength too: engineers think in metres.
  const fTicks = [1 / 100, 1 / 60, 1 / 40, 1 / 25, 1 / 15, 1 / 10, 1 / 6, 1 / 4, 1 / 2];
  const xTicks = { tickmode: 'array', tickvals: fTicks, ticktext: fTicks.map((v) => `${v.toPrecision(2)}<br>(${Math.round(1 / v)} m)`) };
  const layout = baseLayout({
    showlegend: false,
    margin: { l: 62, r: 14, t: 30, b: 58 },
    xaxis: { ...axis([0, 0.45], 'spatial frequency (cycle/m), wavelength'), ...xTicks, anchor: 'y' },
    yaxis: { ...axis([0, 1], `PSD (${unit})`), anchor: 'x' },
    xaxis2: { ...axis([0.55, 1], 'spatial frequency (cycle/m), wavelength'), ...xTicks, anchor: 'y2' },
    yaxis2: { ...axis([0, 1], ''), anchor: 'x2' },
    annotations,
  });
  return P().react(node, traces, layout, PLOT_CONFIG);
}

/**
 * History of a section across runs: 200 m SD (max) and worst versine peak per run.
 * @param {HTMLElement} node
 * @param {Array} history [{run_id, run_started_at, sd_max_vertical_mm, ..., worst_level}]
 * @param {string[]} order level names
 * @param {(runId:any)=>void} [onPick] click on a point
 */
export function renderHistory(node, history, order, onPick) {
  const rows = [...history].sort((a, b) => String(a.run_started_at).localeCompare(String(b.run_started_at)));
  const x = rows.map((r) => r.run_started_at);
  const ids = rows.map((r) => r.run_id);
  const s = (key, name, ya, col, dash) => ({
    x, y: rows.map((r) => r[key]), yaxis: ya, type: 'scatter', mode: 'lines+markers', name,
    line: { color: col, width: 1.5, dash }, marker: { size: 7 }, customdata: ids,
    hovertemplate: `run %{customdata}<br>%{x|%Y-%m-%d %H:%M}<br>${name} %{y:.2f} mm<extra></extra>`,
  });
  const traces = [
    s('sd_max_vertical_mm', 'SD 200 m vertical', 'y', RUN_COLOR),
    s('sd_max_lateral_mm', 'SD 200 m lateral', 'y', LAT_COLOR),
    s('worst_peak_vertical_mm', 'worst |versine| vertical', 'y2', RUN_COLOR, 'dot'),
    s('worst_peak_lateral_mm', 'worst |versine| lateral', 'y2', LAT_COLOR, 'dot'),
    {
      x, y: rows.map(() => 0), yaxis: 'y3', type: 'scatter', mode: 'markers', name: 'worst level', showlegend: false,
      marker: { size: 11, symbol: 'square', color: rows.map((r) => (r.worst_level ? color(r.worst_level, order) : COLORS.ok)) },
      customdata: ids, text: rows.map((r) => plotText(r.worst_level || 'ok')),
      hovertemplate: 'run %{customdata}: %{text}<extra></extra>',
    },
  ];
  // Pad the time axis by a day either side (one run alone would otherwise span milliseconds).
  const t = x.map((v) => new Date(v).getTime()).filter(Number.isFinite);
  const day = 86_400_000;
  const xRange = t.length ? [new Date(Math.min(...t) - day).toISOString(), new Date(Math.max(...t) + day).toISOString()] : undefined;
  const layout = baseLayout({
    margin: { l: 62, r: 14, t: 26, b: 36 },
    xaxis: { type: 'date', anchor: 'y3', gridcolor: '#eceef1', range: xRange },
    yaxis: yAxis('SD (mm)', [0.56, 1], { rangemode: 'tozero', zeroline: false }),
    yaxis2: yAxis('peak (mm)', [0.16, 0.5], { rangemode: 'tozero', zeroline: false }),
    yaxis3: { domain: [0, 0.08], visible: false, fixedrange: true },
  });
  const done = P().react(node, traces, layout, PLOT_CONFIG);
  if (onPick) {
    node.removeAllListeners && node.removeAllListeners('plotly_click');
    node.on('plotly_click', (ev) => { const p = ev.points && ev.points[0]; if (p && p.customdata !== undefined) onPick(p.customdata); });
  }
  return done;
}

/**
 * Chainage strip of a whole line: sections coloured by their latest condition, station names,
 * exceedance markers above the bar.
 * @param {HTMLElement} node
 * @param {object} line line item from GET /api/v1/lines
 * @param {Array} exceedances latest exceedances along the line
 * @param {string[]} order
 * @param {(exc:object)=>void} [onPick]
 */
export function renderStrip(node, line, exceedancesIn, order, onPick) {
  // Most severe drawn last (on top) and a little higher, so an urgent defect is not hidden by targets.
  const exceedances = [...exceedancesIn].sort((a, b) => severity(a.level, order) - severity(b.level, order));
  const sections = line.sections || [];
  const names = new Map((line.stations || []).map((s) => [s.code, s.name || s.code]));
  const stationName = (code) => names.get(code) || code;
  const lo = sections.length ? Math.min(...sections.map((s) => s.start_m)) : 0;
  const hi = sections.length ? Math.max(...sections.map((s) => s.end_m)) : (line.length_m || 1000);
  const shapes = sections.map((s) => ({
    type: 'rect', xref: 'x', yref: 'y', x0: s.start_m, x1: s.end_m, y0: 0, y1: 1,
    fillcolor: s.latest ? color(s.latest.worst_level, order) : COLORS.none,
    opacity: s.latest ? 0.85 : 0.35, line: { color: '#ffffff', width: 2 },
  }));
  const stationX = [];
  const stationText = [];
  for (const s of sections) {
    if (!stationX.includes(s.start_m)) { stationX.push(s.start_m); stationText.push(stationName(s.from_station)); }
    if (!stationX.includes(s.end_m)) { stationX.push(s.end_m); stationText.push(stationName(s.to_station)); }
  }
  const traces = [
    {
      // Invisible hover targets over each section's bar.
      x: sections.map((s) => (s.start_m + s.end_m) / 2), y: sections.map(() => 0.5), type: 'scatter', mode: 'markers',
      marker: { size: 1, opacity: 0 }, name: 'sections', showlegend: false,
      text: sections.map((s) => `${plotText(stationName(s.from_station))} → ${plotText(stationName(s.to_station))} (${plotText(s.code)}): ${chainage(s.start_m)} – ${chainage(s.end_m)}<br>`
        + (s.latest ? `worst level: ${plotText(s.latest.worst_level || 'ok')}` : 'no analysed run')),
      hovertemplate: '%{text}<extra></extra>',
    },
    {
      x: stationX, y: stationX.map(() => -0.35), type: 'scatter', mode: 'text+markers', text: stationText.map(plotText),
      textposition: 'bottom center', marker: { symbol: 'line-ns-open', size: 14, color: '#1d2330' },
      textfont: { size: 11 }, name: 'stations', showlegend: false, hoverinfo: 'skip', cliponaxis: false,
    },
    {
      x: exceedances.map((e) => e.peak_m), y: exceedances.map((e) => 1.2 + 0.2 * severity(e.level, order)), type: 'scatter', mode: 'markers',
      marker: { symbol: 'triangle-down', size: 11, color: exceedances.map((e) => color(e.level, order)), line: { color: '#1d2330', width: 0.8 } },
      name: 'exceedances', showlegend: false,
      text: exceedances.map((e) => `${plotText(e.level)}: ${plotText(e.channel)} ${plotText(e.kind)} ${e.peak_mm.toFixed(1)} mm at ${chainage(e.peak_m)}`
        + (e.section ? ` (${plotText(e.section)})` : '')),
      hovertemplate: '%{text}<extra></extra>', customdata: exceedances.map((_, i) => i),
      meta: { role: 'exceedance' },
    },
  ];
  const layout = baseLayout({
    showlegend: false,
    margin: { l: 14, r: 14, t: 6, b: 30 },
    xaxis: chainageAxis(lo, hi, { title: null, showgrid: false, range: [lo - 0.01 * (hi - lo), hi + 0.01 * (hi - lo)] }),
    yaxis: { range: [-1.3, 2.0], visible: false, fixedrange: true },
    shapes,
  });
  const done = P().react(node, traces, layout, PLOT_CONFIG);
  node.on('plotly_relayout', (ev) => {
    const r = relayoutRange(ev);
    if (!r) return;
    const [a, b] = r === 'auto' ? [lo, hi] : r;
    const t = chainageTicks(a, b, 8);
    P().relayout(node, { 'xaxis.tickvals': t.tickvals, 'xaxis.ticktext': t.ticktext });
  });
  if (onPick) {
    node.on('plotly_click', (ev) => {
      const p = ev.points && ev.points.find((q) => q.data.meta && q.data.meta.role === 'exceedance');
      if (p) onPick(exceedances[p.customdata]);
    });
  }
  return done;
}
