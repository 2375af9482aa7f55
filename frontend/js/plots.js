// The dashboard's charts: linked versine + profile charts along chainage (ChainageViewer), the PSD
// against the FRA classes, a section's history across runs, and a line's chainage strip.
// Common helpers (plotly loading, axes, margin labels, text alternatives) are in charts.js.
//
// Chainage axes carry km+m tick labels computed here (plotly's number formats cannot express km+m);
// they are recomputed whenever the visible range changes. Labels of levels and classes sit in the
// right margin, outside the data, spread apart so that none covers another.

import {
  LABEL_MARGIN_PX, PLOT_CONFIG, baseLayout, chainageAxis, chainageText, loadPlotly, marginLabels, peakOf,
  plotText, relayoutRange, setCaption, unitText, yAxis,
} from './charts.js';
import { chainage, chainageTicks, num } from './format.js';
import { COLORS, CONDITIONS, color, condition, severity } from './levels.js';
import { axisTime, browserOffset, itemTimeText, offsetLabel, parseOffset } from './times.js';

const P = () => window.Plotly;

export { plotText } from './charts.js';

const RUN_COLOR = '#1f5fa8';
const RUN_FILL = 'rgba(31,95,168,0.18)';
const LAT_COLOR = '#6a3fa0';
const LAT_FILL = 'rgba(106,63,160,0.18)';
export const REF_COLOR = '#e8710a';
// The reference is drawn first (under the run), slightly wider, so that both stay visible where they agree.
const REF_STYLE = { name: 'reference (recording car)', colour: REF_COLOR, fill: 'rgba(232,113,10,0.15)', legendgroup: 'ref', role: 'reference', width: 2.2, opacity: 0.75 };
const SPEED_COLOR = '#3d7f5c';

/** Height in px of a subplot with y-domain `domain` inside a chart `node` with `margin`. */
function subplotHeight(node, margin, domain) {
  const h = Math.max(120, (node.clientHeight || 400) - margin.t - margin.b);
  return h * (domain[1] - domain[0]);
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
      x, y: ch.min, yaxis: o.yaxis, type: 'scatter', mode: 'lines', line: { width: 0, color: o.colour },
      hoverinfo: 'skip', showlegend: false, legendgroup: o.legendgroup, name: `${o.name} min`,
    });
    traces.push({
      x, y: ch.max, yaxis: o.yaxis, type: 'scatter', mode: 'lines', line: { width: 0, color: o.colour },
      fill: 'tonexty', fillcolor: o.fill, hoverinfo: 'skip', showlegend: false, legendgroup: o.legendgroup,
      name: `${o.name} min–max`,
    });
  }
  traces.push({
    x, y: ch.value, yaxis: o.yaxis, type: 'scatter', mode: 'lines', line: { width: o.width || 1.3, color: o.colour, dash: o.dash || 'solid' },
    opacity: o.opacity || 1,
    name: o.name, legendgroup: o.legendgroup, showlegend: o.showlegend !== false, text,
    hovertemplate: `%{text}<br>${o.quantity} %{y:.2f} mm<extra>${o.name}</extra>`,
    meta: { role: o.role || 'run', channel },
  });
  return traces;
}

/** Largest |value| of a channel inside [lo, hi], using the min/max envelope when downsampled. */
function windowPeak(resp, channel, lo, hi) {
  const ch = resp && resp.channels && resp.channels[channel];
  if (!ch) return null;
  const xs = [];
  const ys = [];
  const series = Array.isArray(ch.min) && Array.isArray(ch.max) ? [ch.min, ch.max] : [ch.value];
  resp.distance_m.forEach((x, i) => {
    if (x < lo || x > hi) return;
    for (const s of series) { xs.push(x); ys.push(s[i]); }
  });
  return peakOf(xs, ys);
}

/** Symmetric y range [-a, a] covering the data of both responses in the window and the levels. */
function symmetricRange(resps, channel, lo, hi, extra) {
  let a = 0;
  for (const r of resps) {
    const p = windowPeak(r, channel, lo, hi);
    if (p) a = Math.max(a, Math.abs(p.value));
  }
  for (const v of extra) if (Number.isFinite(v)) a = Math.max(a, Math.abs(v));
  a = a > 0 ? a * 1.1 : 1;
  return [-a, a];
}

/** Data range [lo, hi] of a channel in the window (for the profile rows), padded. */
function dataRange(resps, channel, lo, hi) {
  let mn = Infinity;
  let mx = -Infinity;
  for (const r of resps) {
    const ch = r && r.channels && r.channels[channel];
    if (!ch) continue;
    const series = Array.isArray(ch.min) && Array.isArray(ch.max) ? [ch.min, ch.max] : [ch.value];
    r.distance_m.forEach((x, i) => {
      if (x < lo || x > hi) return;
      for (const s of series) {
        const v = s[i];
        if (v !== null && Number.isFinite(v)) { mn = Math.min(mn, v); mx = Math.max(mx, v); }
      }
    });
  }
  if (!Number.isFinite(mn)) return [-1, 1];
  const pad = Math.max(0.5, 0.08 * (mx - mn));
  return [mn - pad, mx + pad];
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

/** Level labels ("target ±6 mm") in the right margin of a versine subplot, beside the +threshold lines. */
function toleranceLabels(thresholds, yref, order, range, heightPx) {
  const items = thresholds.map((t) => ({ y: t.threshold_mm, text: `${plotText(t.level)} ±${Number(t.threshold_mm.toFixed(1))} mm`, color: color(t.level, order) }));
  return marginLabels(items, { xref: 'paper', x: 1, yref, range, heightPx, minGapPx: 15 });
}

function exceedanceTrace(list, channel, yaxis, order) {
  const items = list.filter((e) => e.channel === channel);
  return {
    x: items.map((e) => e.peak_m), y: items.map((e) => e.peak_mm), yaxis, type: 'scatter', mode: 'markers',
    marker: { size: 10, symbol: 'diamond', color: items.map((e) => color(e.level, order)), line: { color: '#1d2330', width: 1 } },
    name: 'exceedance peaks', legendgroup: 'exc', showlegend: channel === 'vertical' && items.length > 0,
    text: items.map((e) => `${plotText(e.level)} (${plotText(e.kind)}) at ${chainage(e.peak_m)}<br>peak ${e.peak_mm.toFixed(1)} mm, `
      + `threshold ±${e.threshold_mm} mm, length ${(e.length_m ?? e.end_m - e.start_m).toFixed(1)} m`),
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
   * @param {string} [o.axisTitle] x-axis title; "distance travelled (km+m)" for runs not on a line
   * @param {(err:Error)=>void} [o.onRefError] the reference overlay could not be fetched
   */
  constructor(o) {
    Object.assign(this, {
      fetchRef: null, extent: null, tolerances: [], order: [], exceedances: [], statusEl: null,
      axisTitle: 'chainage (km+m)', onRefError: null,
    }, o);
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
    this.statusEl.textContent = `Could not load this window: ${err.message}. Zoom or pan again to retry.`;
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
    const refFailed = (err) => { if (this.onRefError) this.onRefError(err); return null; };
    // The chart library loads while the data are fetched (only pages that draw load it at all).
    const [ver, pro, refVer, refPro] = await Promise.all([
      this.fetchRun('versine', params),
      this.fetchRun('profile', params),
      wantRef ? this.fetchRef('versine', params).catch(refFailed) : null,
      wantRef ? this.fetchRef('profile', params).catch(refFailed) : null,
      loadPlotly(),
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
    this.describe(ver, lo, hi);
  }

  describe(resp, lo, hi) {
    const vp = windowPeak(resp, 'vertical', lo, hi);
    const lp = windowPeak(resp, 'lateral', lo, hi);
    const inWin = this.exceedances.filter((e) => isVersineKind(e.kind) && e.peak_m >= lo && e.peak_m <= hi);
    const peakText = (p) => (p ? `${num(Math.abs(p.value), 1)} mm at ${chainage(p.at)}` : 'no data');
    setCaption(this.versineEl, `10 m chord versine, vertical and lateral, in mm along ${this.axisTitle.replace(/ \(km\+m\)$/, '')} `
      + `${chainage(lo)} to ${chainage(hi)}: largest vertical ${peakText(vp)}, largest lateral ${peakText(lp)}; `
      + `${inWin.length} exceedance peak${inWin.length === 1 ? '' : 's'} in this window`
      + `${this.thresholdsFor('vertical').length ? `; levels ${this.thresholdsFor('vertical').map((t) => `${t.level} ±${t.threshold_mm} mm`).join(', ')}` : ''}.`);
    const pr = this.data.pro;
    const sp = (pr.speed_kmh || []).filter((v) => v !== null && Number.isFinite(v));
    const pv = windowPeak(pr, 'vertical', lo, hi);
    const pl = windowPeak(pr, 'lateral', lo, hi);
    setCaption(this.profileEl, `Estimated vertical and lateral profile in mm and speed in km/h from ${chainage(lo)} to ${chainage(hi)}: `
      + `largest vertical ${peakText(pv)}, largest lateral ${peakText(pl)}`
      + (sp.length ? `, speed ${Math.round(Math.min(...sp))} to ${Math.round(Math.max(...sp))} km/h.` : '.'));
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

  /** Right margin: room for the level labels when there are levels, else a narrow one (same on both charts). */
  rightMargin() {
    return this.thresholdsFor('vertical').length || this.thresholdsFor('lateral').length ? LABEL_MARGIN_PX : 20;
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
    const peaks = (ch) => exc.filter((e) => e.channel === ch && e.peak_m >= lo && e.peak_m <= hi).map((e) => e.peak_mm);
    const rv = symmetricRange([ver, refVer], 'vertical', lo, hi, [...tv.map((t) => t.threshold_mm), ...peaks('vertical')]);
    const rl = symmetricRange([ver, refVer], 'lateral', lo, hi, [...tl.map((t) => t.threshold_mm), ...peaks('lateral')]);
    const margin = { l: 62, r: this.rightMargin(), t: 26, b: 40 };
    const dv = [0.54, 1];
    const dl = [0, 0.46];
    const layout = baseLayout({
      margin,
      xaxis: chainageAxis(lo, hi, { anchor: 'y2', title: { text: this.axisTitle, font: { size: 11 }, standoff: 4 } }),
      yaxis: yAxis('vertical versine (mm)', dv, { range: rv }),
      yaxis2: yAxis('lateral versine (mm)', dl, { range: rl }),
      shapes: [...toleranceShapes(tv, 'y', x0, x1, this.order), ...toleranceShapes(tl, 'y2', x0, x1, this.order)],
      annotations: [
        ...toleranceLabels(tv, 'y', this.order, rv, subplotHeight(this.versineEl, margin, dv)),
        ...toleranceLabels(tl, 'y2', this.order, rl, subplotHeight(this.versineEl, margin, dl)),
      ],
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
        x: pro.distance_m, y: pro.speed_kmh, yaxis: 'y3', type: 'scatter', mode: 'lines', line: { width: 1.3, color: SPEED_COLOR },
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
      // Same margins as the versine chart: the two linked charts share their chainage scale on screen.
      margin: { l: 62, r: this.rightMargin(), t: 26, b: 40 },
      xaxis: chainageAxis(lo, hi, { anchor: 'y3', title: { text: this.axisTitle, font: { size: 11 }, standoff: 4 } }),
      yaxis: yAxis('vertical (mm)', [0.62, 1], { range: dataRange([pro, refPro], 'vertical', lo, hi) }),
      yaxis2: yAxis('lateral (mm)', [0.27, 0.58], { range: dataRange([pro, refPro], 'lateral', lo, hi) }),
      yaxis3: yAxis('speed (km/h)', [0, 0.2], { rangemode: 'tozero', zeroline: false }),
      shapes,
    });
    return P().react(this.profileEl, traces, layout, PLOT_CONFIG);
  }
}

// ------------------------------------------------------------------------------------------------ PSD

/**
 * PSD of both channels on log-log axes against the FRA class curves 1–6 (grey; the assigned class
 * darker). Class numbers sit right of each curve's end, spread apart with a short leader line.
 * @param {HTMLElement} node
 * @param {object} psd {vertical:{freq_cpm, psd, unit, fra_class, class_curves, convention}, lateral:{...}}
 */
export async function renderPsd(node, psd) {
  await loadPlotly();
  const traces = [];
  const annotations = [];
  const margin = { l: 62, r: 30, t: 30, b: 58 };
  const domains = { x: [0, 0.43], x2: [0.57, 0.97] };
  const channels = [['vertical', 'x', 'y', RUN_COLOR], ['lateral', 'x2', 'y2', LAT_COLOR]];
  let unit = 'mm²/(cycle/m)';
  const ranges = {};
  const captions = [];
  for (const [ch, xa, ya, col] of channels) {
    const d = psd && psd[ch];
    const mid = (domains[xa][0] + domains[xa][1]) / 2;
    if (!d || !Array.isArray(d.freq_cpm) || !d.freq_cpm.length) {
      annotations.push({ xref: 'paper', yref: 'paper', x: mid, y: 0.5, showarrow: false,
        text: `${ch}: no PSD (the analysed stretch is shorter than two of the longest wavelengths)` });
      captions.push(`${ch}: no PSD`);
      continue;
    }
    if (d.psd_unit || d.unit) unit = unitText(d.psd_unit || d.unit);
    const f = d.freq_cpm;
    const wavelength = f.map((v) => (v > 0 ? 1 / v : null));
    const curves = d.class_curves || {};
    const positive = (arr) => arr.filter((v) => v !== null && v > 0);
    const all = [...positive(d.psd), ...Object.values(curves).flatMap(positive)];
    const yr = [Math.log10(Math.min(...all)) - 0.15, Math.log10(Math.max(...all)) + 0.15];
    ranges[ya] = yr;
    const heightPx = subplotHeight(node, margin, [0, 1]);
    const classItems = [];
    for (const cls of Object.keys(curves).sort()) {
      const assigned = String(d.fra_class) === String(cls);
      traces.push({
        x: f, y: curves[cls], xaxis: xa, yaxis: ya, type: 'scatter', mode: 'lines',
        line: { color: assigned ? '#5d6675' : '#b8bec8', width: assigned ? 1.8 : 1, dash: assigned ? 'solid' : 'dot' },
        name: `FRA class ${cls}`, showlegend: false, customdata: wavelength,
        hovertemplate: `FRA class ${cls}<br>%{x:.3g} cycle/m (λ %{customdata:.1f} m)<br>%{y:.3g} ${unit}<extra></extra>`,
        meta: { role: 'fra', cls },
      });
      let k = curves[cls].length - 1;
      while (k >= 0 && !(curves[cls][k] > 0)) k -= 1;
      if (k >= 0) classItems.push({ cls, assigned, x: Math.log10(f[k]), y: Math.log10(curves[cls][k]) });
    }
    // Class numbers right of the curve ends, pushed apart where the curves run close together.
    const labels = marginLabels(classItems.map((c) => ({ y: c.y, text: c.cls })), { yref: ya, range: yr, heightPx, minGapPx: 15 });
    const byY = new Map(labels.map((a) => [a.y, a]));
    for (const c of classItems) {
      const a = byY.get(c.y);
      if (!a) continue;
      annotations.push({
        xref: xa, yref: ya, x: c.x, y: c.y, text: `<b>${c.cls}</b>`, showarrow: true, arrowhead: 0, arrowwidth: 0.7,
        arrowcolor: '#9aa3af', ax: 14, ay: -a.yshift, xanchor: 'left', yanchor: 'middle',
        font: { size: 10, color: c.assigned ? '#1d2330' : '#6b7380' }, meta: { role: 'fra-label', cls: c.cls },
      });
    }
    traces.push({
      x: f, y: d.psd, xaxis: xa, yaxis: ya, type: 'scatter', mode: 'lines', line: { color: col, width: 2.2 },
      name: `${ch} (measured)`, customdata: wavelength,
      hovertemplate: `${ch}<br>%{x:.3g} cycle/m (λ %{customdata:.1f} m)<br>%{y:.3g} ${unit}<extra></extra>`,
      meta: { role: 'measured', channel: ch },
    });
    const cls = d.fra_class === null || d.fra_class === undefined ? 'none' : `FRA class ${d.fra_class}`;
    annotations.push({ xref: 'paper', yref: 'paper', x: mid, y: 1.0, yanchor: 'bottom', showarrow: false,
      text: `<b>${ch[0].toUpperCase()}${ch.slice(1)}</b> – assigned ${cls}`, font: { size: 12 } });
    captions.push(`${ch}: assigned ${cls}, ${f.length} frequencies from ${f[0].toPrecision(2)} to ${f[f.length - 1].toPrecision(2)} cycle/m`);
  }
  const axis = (domain, title) => ({ type: 'log', domain, title: { text: title, font: { size: 11 } }, gridcolor: '#eceef1', exponentformat: 'power', dtick: 1 });
  // Frequency ticks labelled with their wavelength too: engineers think in metres.
  const fTicks = [1 / 100, 1 / 60, 1 / 40, 1 / 25, 1 / 15, 1 / 10, 1 / 6, 1 / 4, 1 / 2];
  const xTicks = { tickmode: 'array', tickvals: fTicks, ticktext: fTicks.map((v) => `${v.toPrecision(2)}<br>(${Math.round(1 / v)} m)`) };
  const fTitle = 'spatial frequency (cycle/m) and wavelength';
  const layout = baseLayout({
    showlegend: false,
    margin,
    xaxis: { ...axis(domains.x, fTitle), ...xTicks, anchor: 'y' },
    yaxis: { ...axis([0, 1], `PSD (${unit})`), anchor: 'x', range: ranges.y },
    xaxis2: { ...axis(domains.x2, fTitle), ...xTicks, anchor: 'y2' },
    yaxis2: { ...axis([0, 1], `PSD (${unit})`), anchor: 'x2', range: ranges.y2 },
    annotations,
  });
  setCaption(node, `Power spectral density of the profile in ${unit} against spatial frequency on log-log axes, `
    + `with the FRA class curves 1 to 6 (class 6 is the smoothest track). ${captions.join('; ')}.`);
  return P().react(node, traces, layout, PLOT_CONFIG);
}

// ------------------------------------------------------------------------------------------------ history

/**
 * History of a section across runs: 200 m SD (max) and worst |10 m versine| per run, and the worst
 * level of each run as a coloured square (legend entries per level).
 * The time axis is in the zone of the newest run's recording (its title says which); hover texts
 * give each run's own recording time and zone.
 * @param {HTMLElement} node
 * @param {Array} history [{run_id, run_started_at, run_started_at_utc_offset, sd_max_vertical_mm, ..., worst_level}]
 * @param {string[]} order level names
 * @param {(runId:any)=>void} [onPick] click on a point
 */
export async function renderHistory(node, history, order, onPick) {
  await loadPlotly();
  const rows = [...history].sort((a, b) => Date.parse(a.run_started_at) - Date.parse(b.run_started_at));
  // The axis is in the zone of the newest recording that gave one (runs without a recording time
  // are placed at their upload); without any, in the browser's zone.
  const zoned = [...rows].reverse().find((r) => parseOffset(r.run_started_at_utc_offset) !== null);
  const axisOffset = zoned ? parseOffset(zoned.run_started_at_utc_offset) : browserOffset();
  const x = rows.map((r) => axisTime(r.run_started_at, axisOffset));
  const ids = rows.map((r) => r.run_id);
  const when = rows.map(itemTimeText);
  const s = (key, name, ya, col, dash) => ({
    x, y: rows.map((r) => r[key] ?? null), yaxis: ya, type: 'scatter', mode: 'lines+markers', name,
    line: { color: col, width: 1.5, dash }, marker: { size: 7, symbol: dash ? 'circle-open' : 'circle' }, customdata: ids, text: when,
    hovertemplate: `run #%{customdata}<br>%{text}<br>${name} %{y:.2f} mm<extra></extra>`,
    meta: { role: 'history', key },
  });
  const traces = [
    s('sd_max_vertical_mm', 'largest 200 m SD vertical', 'y', RUN_COLOR),
    s('sd_max_lateral_mm', 'largest 200 m SD lateral', 'y', LAT_COLOR),
    s('worst_peak_vertical_mm', 'largest |10 m versine| vertical', 'y2', RUN_COLOR, 'dot'),
    s('worst_peak_lateral_mm', 'largest |10 m versine| lateral', 'y2', LAT_COLOR, 'dot'),
  ];
  // One trace per condition, so that the legend says what each colour of square means.
  const condOf = (r) => (r.worst_level ? condition(r.worst_level, order) : 'ok');
  for (const c of CONDITIONS) {
    const idx = rows.map((r, i) => (condOf(r) === c ? i : -1)).filter((i) => i >= 0);
    if (!idx.length) continue;
    traces.push({
      x: idx.map((i) => x[i]), y: idx.map(() => 0), yaxis: 'y3', type: 'scatter', mode: 'markers',
      name: `worst level: ${c === 'ok' ? 'within all levels' : c}`, legendgroup: 'level',
      marker: { size: 11, symbol: 'square', color: COLORS[c] }, customdata: idx.map((i) => ids[i]),
      text: idx.map((i) => `${when[i]}: ${plotText(rows[i].worst_level || 'no level exceeded')}`),
      hovertemplate: 'run #%{customdata}<br>%{text}<extra></extra>', meta: { role: 'level', condition: c },
    });
  }
  const annotations = [];
  const empty = (keys) => rows.every((r) => keys.every((k) => r[k] === null || r[k] === undefined));
  if (empty(['sd_max_vertical_mm', 'sd_max_lateral_mm'])) {
    annotations.push({ xref: 'paper', yref: 'y domain', x: 0.5, y: 0.5, showarrow: false, text: 'no 200 m SD: the covered stretches are shorter than 200 m', font: { color: '#5d6675' } });
  }
  if (empty(['worst_peak_vertical_mm', 'worst_peak_lateral_mm'])) {
    annotations.push({ xref: 'paper', yref: 'y2 domain', x: 0.5, y: 0.5, showarrow: false, text: 'no versine values stored for these runs', font: { color: '#5d6675' } });
  }
  // Pad the time axis by a day either side (one run alone would otherwise span milliseconds).
  const t = x.map((v) => Date.parse(`${v}Z`)).filter(Number.isFinite);
  const day = 86_400_000;
  const iso = (ms) => new Date(ms).toISOString().slice(0, 19);
  const xRange = t.length ? [iso(Math.min(...t) - day), iso(Math.max(...t) + day)] : undefined;
  const layout = baseLayout({
    margin: { l: 62, r: 14, t: 8, b: 44 },
    legend: { orientation: 'h', x: 0, y: -0.22, yanchor: 'top', font: { size: 11 } },
    xaxis: { type: 'date', anchor: 'y3', gridcolor: '#eceef1', range: xRange,
      title: { text: `run recorded (${offsetLabel(axisOffset)})`, font: { size: 11 }, standoff: 2 } },
    yaxis: yAxis('SD (mm)', [0.62, 1], { rangemode: 'tozero', zeroline: false }),
    yaxis2: yAxis('|versine| (mm)', [0.2, 0.56], { rangemode: 'tozero', zeroline: false }),
    yaxis3: { domain: [0, 0.1], fixedrange: true, showticklabels: false, showgrid: false, zeroline: false },
    annotations: [...annotations, { xref: 'paper', x: 0, xanchor: 'right', xshift: -4, yref: 'y3 domain', y: 0.5,
      showarrow: false, text: 'worst level', font: { size: 10, color: '#5d6675' } }],
  });
  const levels = CONDITIONS.filter((c) => rows.some((r) => condOf(r) === c));
  setCaption(node, `History of this section over ${rows.length} run${rows.length === 1 ? '' : 's'}`
    + (rows.length ? ` from ${when[0]} to ${when[when.length - 1]}` : '')
    + `: largest 200 m SD and largest |10 m versine| per run, in mm, and each run's worst level (${levels.join(', ') || 'none'}).`);
  const done = await P().react(node, traces, layout, PLOT_CONFIG);
  if (onPick) {
    if (node.removeAllListeners) node.removeAllListeners('plotly_click');
    node.on('plotly_click', (ev) => { const p = ev.points && ev.points[0]; if (p && p.customdata !== undefined) onPick(p.customdata); });
  }
  return done;
}

// ------------------------------------------------------------------------------------------------ strip

/**
 * Chainage strip of a whole line: sections coloured by their latest condition, station names,
 * exceedance markers above the bar.
 * @param {HTMLElement} node
 * @param {object} line line item from GET /api/v1/lines
 * @param {Array} exceedances latest exceedances along the line
 * @param {string[]} order
 * @param {(exc:object)=>void} [onPick]
 */
export async function renderStrip(node, line, exceedancesIn, order, onPick, opts = {}) {
  const checked = opts.checked !== false; // false: the line has no tolerance table, nothing was checked
  await loadPlotly();
  // Most severe drawn last (on top) and a little higher, so an urgent defect is not hidden by targets.
  const exceedances = [...exceedancesIn].sort((a, b) => severity(a.level, order) - severity(b.level, order));
  const sections = line.sections || [];
  const names = new Map((line.stations || []).map((s) => [s.code, s.name || s.code]));
  const stationName = (code) => names.get(code) || code;
  const lo = sections.length ? Math.min(...sections.map((s) => s.start_m)) : 0;
  const hi = sections.length ? Math.max(...sections.map((s) => s.end_m)) : (line.length_m || 1000);
  const shapes = sections.map((s) => ({
    type: 'rect', xref: 'x', yref: 'y', x0: s.start_m, x1: s.end_m, y0: 0, y1: 1,
    // Without a table a section is "not checked", unless its result holds exceedances (judged then).
    fillcolor: !s.latest ? COLORS.none : checked || s.latest.n_exceedances ? color(s.latest.worst_level, order) : COLORS.unchecked,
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
        + (!s.latest ? 'no analysed run' : checked || s.latest.n_exceedances ? `worst level: ${plotText(s.latest.worst_level || 'ok')}` : 'analysed; not checked (no tolerance table)')),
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
    margin: { l: 14, r: 14, t: 6, b: 40 },
    xaxis: chainageAxis(lo, hi, { showgrid: false, range: [lo - 0.01 * (hi - lo), hi + 0.01 * (hi - lo)],
      title: { text: 'chainage (km+m)', font: { size: 11 }, standoff: 2 } }),
    yaxis: { range: [-1.3, 2.0], visible: false, fixedrange: true },
    shapes,
  });
  const counts = !checked ? [`${sections.filter((s) => s.latest).length} analysed, not checked against levels`]
    : CONDITIONS.map((c) => [c, sections.filter((s) => s.latest && condition(s.latest.worst_level, order) === c).length])
      .filter(([, n]) => n).map(([c, n]) => `${n} ${c}`);
  const noData = sections.filter((s) => !s.latest).length;
  setCaption(node, `Chainage strip of line ${line.code} from ${chainage(lo)} to ${chainage(hi)}: ${sections.length} sections`
    + `${counts.length ? ` (${counts.join(', ')}${noData ? `, ${noData} without data` : ''})` : noData ? ', none analysed yet' : ''}; `
    + `${exceedances.length} exceedance${exceedances.length === 1 ? '' : 's'} of the latest runs marked; the table below lists the sections.`);
  const done = await P().react(node, traces, layout, PLOT_CONFIG);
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
