// Issue 12 page parts used by the shared pages through small hooks: report download links (run,
// section and line pages), the measure set's channels with ride quality (section and run pages), and
// the measure-set choice of a line (engineers). Owned by the reports feature (docs/reports.md).

import { api, hasRole } from './api.js';
import { el, replace } from './dom.js';
import { errorBox } from './notices.js';
import { COLORS, CONDITIONS } from './levels.js';
import { PLOT_CONFIG, chainageAxis, chartFigure, loadPlotly, plotText, relayoutRange } from './charts.js';

const P = () => window.Plotly;
const enc = encodeURIComponent;

/**
 * "Report PDF" / "Report CSV" links.
 * @param {{runId?: string|number, line?: string, from?: string, to?: string}} what a run, or a line over a period
 * @param {string} [idPrefix] element ids: `${idPrefix}-pdf`, `${idPrefix}-csv`
 */
export function reportLinks(what, idPrefix = 'report') {
  const base = what.runId !== undefined
    ? `/api/v1/runs/${enc(what.runId)}/report`
    : `/api/v1/lines/${enc(what.line)}/report`;
  const q = new URLSearchParams();
  if (what.from) q.set('from', what.from);
  if (what.to) q.set('to', what.to);
  const query = q.toString() ? `?${q}` : '';
  return el('span', { class: 'actions report-links' },
    el('a', { class: 'button', id: `${idPrefix}-pdf`, href: `${base}.pdf${query}`, download: '',
      title: 'exception report: header, exception list with km+m / lat-lon / nearest station, distance plots' }, 'Report PDF'),
    el('a', { class: 'button', id: `${idPrefix}-csv`, href: `${base}.csv${query}`, download: '' }, 'Report CSV'));
}

/**
 * A line's report over a period: two date fields and the download links (updated as the dates change).
 * @param {string} lineCode
 */
export function lineReportPicker(lineCode) {
  const from = el('input', { type: 'date', id: 'report-from', 'aria-label': 'first day' });
  const to = el('input', { type: 'date', id: 'report-to', 'aria-label': 'last day' });
  const links = el('span', { id: 'line-report-links' });
  const update = () => replace(links, reportLinks({ line: lineCode, from: from.value, to: to.value }, 'line-report'));
  from.addEventListener('change', update);
  to.addEventListener('change', update);
  update();
  return el('div', { class: 'report-picker' },
    el('label', { for: 'report-from' }, 'Line report: recorded from'), from,
    el('label', { for: 'report-to' }, 'to'), to, links,
    el('span', { class: 'plot-note' }, 'newest run per section in the period (empty: all runs)'));
}

// ------------------------------------------------------------------ measure-set channels

const ROWS = [
  { key: 'set-vertical', title: (set) => `${set} vertical (mm)`, pick: (c) => c.unit === 'mm' && c.channel === 'vertical' },
  { key: 'set-lateral', title: (set) => `${set} lateral (mm)`, pick: (c) => c.unit === 'mm' && c.channel === 'lateral' },
  { key: 'ride-vertical', title: () => 'ride vertical (m/s²)', pick: (c) => c.unit !== 'mm' && c.channel === 'vertical' },
  { key: 'ride-lateral', title: () => 'ride lateral (m/s²)', pick: (c) => c.unit !== 'mm' && c.channel === 'lateral' },
];
const LINE_COLOURS = ['#1f5fa8', '#6a3fa0', '#3d7f5c', '#8a5a00'];

function channelTraces(body) {
  const traces = [];
  const shapes = [];
  const rows = ROWS.filter((r) => body.columns.some(r.pick));
  const gap = 0.04;
  const h = (1 - gap * (rows.length - 1)) / Math.max(rows.length, 1);
  const axes = {};
  const x = body.distance_m;
  rows.forEach((row, i) => {
    const yname = i === 0 ? 'y' : `y${i + 1}`;
    const top = 1 - i * (h + gap);
    axes[i === 0 ? 'yaxis' : `yaxis${i + 1}`] = {
      domain: [Math.max(0, top - h), top], title: { text: row.title(body.measure_set), font: { size: 10 } },
      fixedrange: true, zeroline: true, zerolinecolor: '#c3c9d2', gridcolor: '#eceef1',
    };
    body.columns.filter(row.pick).forEach((c, k) => {
      const colour = LINE_COLOURS[k % LINE_COLOURS.length];
      if (Array.isArray(c.min) && Array.isArray(c.max)) {
        traces.push({ x, y: c.min, yaxis: yname, type: 'scatter', mode: 'lines', line: { width: 0, color: colour },
          hoverinfo: 'skip', showlegend: false, legendgroup: c.column, name: `${c.label} min` });
        traces.push({ x, y: c.max, yaxis: yname, type: 'scatter', mode: 'lines', line: { width: 0, color: colour },
          fill: 'tonexty', fillcolor: 'rgba(31,95,168,0.15)', hoverinfo: 'skip', showlegend: false, legendgroup: c.column,
          name: `${c.label} min–max` });
      }
      traces.push({ x, y: c.value, yaxis: yname, type: 'scatter', mode: 'lines', line: { width: 1.2, color: colour },
        name: plotText(c.label), legendgroup: c.column, meta: { role: 'channel', column: c.column },
        hovertemplate: `${plotText(c.label)}: %{y:.2f} ${plotText(c.unit)}<extra></extra>` });
      if (k === 0) {
        const ranks = [...new Set((c.limits || []).map((lim) => lim.rank))].sort((a, b) => a - b);
        for (const lim of c.limits || []) {
          // colour by the level's rank in its own table (target .. urgent), whatever the level is called
          const i = ranks.indexOf(lim.rank);
          const cond = CONDITIONS[ranks.length === 1 ? 3 : 1 + Math.round((i * 2) / Math.max(ranks.length - 1, 1))];
          for (const sgn of [1, -1]) {
            shapes.push({ type: 'line', xref: 'paper', x0: 0, x1: 1, yref: yname, y0: sgn * lim.value, y1: sgn * lim.value,
              line: { color: COLORS[cond], width: 1, dash: 'dash' } });
          }
        }
      }
    });
  });
  return { traces, shapes, axes, bottom: rows.length > 1 ? `y${rows.length}` : 'y' };
}

/**
 * A panel with the run's measure-set channels (JP versine / EN 13848 D1-D2 / FRA MCOs) and ride quality
 * along chainage, with the line's limits dashed, and what the sensor resolves of each measure.
 * Call `draw()` once the panel is in the document.
 * @param {string|number} runId
 * @param {[number, number]|null} extent chainage range (a section), or null for the whole run
 * @returns {{panel: HTMLElement, draw: () => Promise<void>}}
 */
export function measureChannelsPanel(runId, extent) {
  const fig = chartFigure({ id: 'channels-plot', cls: 'plot plot-channels', label: 'measure-set channels and ride quality along chainage' });
  const plot = fig.plot;
  const note = el('div', { class: 'plot-note', id: 'channels-note' });
  const head = el('h2', { id: 'channels-title' }, 'Measure set and ride quality');
  const panel = el('section', { class: 'panel', id: 'channels-panel' },
    el('div', { class: 'panel-head' }, head,
      el('span', { class: 'plot-note' }, 'the line\'s measure set from the same estimate; ride quality = car-body acceleration 0.4–10 Hz (model-free); limits dashed')),
    fig.figure, note);
  let busy = false;

  async function fetchRange(lo, hi) {
    const width = Math.max(400, plot.clientWidth || 900);
    return api(`/api/v1/runs/${enc(runId)}/channels`, {
      params: { from_m: lo, to_m: hi, max_points: Math.min(4000, Math.max(500, Math.round(width * 1.5))) } });
  }

  async function render(body, range) {
    const { traces, shapes, axes, bottom } = channelTraces(body);
    const x = body.distance_m.filter((v) => v !== null);
    const lo = range ? range[0] : (x.length ? x[0] : 0);
    const hi = range ? range[1] : (x.length ? x[x.length - 1] : 1);
    head.textContent = `Measure set ${body.measure_set} and ride quality`;
    const notes = body.columns.filter((c) => c.note).map((c) => `${c.label}: ${c.note}`);
    note.textContent = [...notes, ...(body.notes || [])].join(' · ')
      + (body.downsampled ? ' · downsampled (min–max band)' : ' · full 0.25 m detail');
    const layout = {
      margin: { l: 62, r: 14, t: 26, b: 40 }, showlegend: true, hovermode: 'x unified',
      legend: { orientation: 'h', x: 0, y: 1.0, yanchor: 'bottom', font: { size: 11 } },
      font: { size: 11 }, xaxis: chainageAxis(lo, hi, { anchor: bottom }), shapes, ...axes,
      height: Math.max(260, 150 * Object.keys(axes).length),
    };
    await P().react(plot, traces, layout, PLOT_CONFIG);
  }

  async function draw() {
    try {
      await loadPlotly();
      const body = await fetchRange(extent ? extent[0] : null, extent ? extent[1] : null);
      if (!body.columns.length) {
        replace(plot, el('p', { class: 'muted' }, 'No measure-set channels stored for this analysis (re-analyse the run).'));
        note.textContent = (body.notes || []).join(' · ');
        return;
      }
      await render(body, extent);
      plot.on('plotly_relayout', async (ev) => {
        const r = relayoutRange(ev);
        if (!r || busy) return;
        busy = true;
        try {
          const [a, b] = r === 'auto' ? (extent || [null, null]) : r;
          await render(await fetchRange(a, b), a === null ? null : [a, b]);
        } finally { busy = false; }
      });
    } catch (err) {
      panel.appendChild(errorBox('The measure-set channels could not be loaded.', err.message));
    }
  }
  return { panel, draw };
}

// ------------------------------------------------------------------ measure set of a line

/**
 * The line's measure set; engineers can change it (the line's runs are then re-analysed).
 * @param {string} lineCode
 * @param {object} user the logged-in user
 */
export function measureSetControl(lineCode, user) {
  const box = el('div', { class: 'measure-set', id: 'measure-set' }, el('span', { class: 'muted' }, 'measure set …'));
  (async () => {
    let cur;
    try { cur = await api(`/api/v1/lines/${enc(lineCode)}/measures`); } catch (err) {
      replace(box, errorBox('Measure set unavailable.', err.message));
      return;
    }
    const label = `${cur.set}${cur.inferred ? ', inferred from the tolerance table' : ''}`;
    if (!hasRole(user, 'engineer')) {
      replace(box, el('span', {}, 'Measure set: ', el('strong', { id: 'measure-set-name' }, label)));
      return;
    }
    const sel = el('select', { id: 'measure-set-select', 'aria-label': 'measure set' },
      cur.sets.map((s) => el('option', { value: s.name, selected: s.name === cur.set }, s.name)));
    const save = el('button', { type: 'button', id: 'measure-set-save' }, 'Apply');
    const msg = el('span', { class: 'plot-note', id: 'measure-set-msg' });
    save.addEventListener('click', async () => {
      save.disabled = true;
      try {
        const res = await api(`/api/v1/lines/${enc(lineCode)}/measures`, { method: 'PUT',
          json: { set: sel.value, ride_thresholds: cur.ride_thresholds, fra_class_spectrum: cur.fra_class_spectrum, reanalyze: true } });
        msg.textContent = `now ${res.set}; ${res.requeued.length} run(s) queued for re-analysis`;
      } catch (err) { msg.textContent = err.message; } finally { save.disabled = false; }
    });
    replace(box, el('label', { for: 'measure-set-select' }, `Measure set (${label})`), sel, save, msg);
  })();
  return box;
}
