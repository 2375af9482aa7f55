// Fused condition of a line (issue 9): the line summary, the section's fused profile with its 1-sigma
// band, contributing and excluded runs (with the reasons), change flags (km+m, size, significance),
// repeatability, the trend of the fused 200 m SD with its forecast, maintenance events, and a run's
// part in the fusion. Hooked into the existing pages with one call each (lines.js, section.js, run.js).

import { api, hasRole } from './api.js';
import { el, table, emptyRow, replace } from './dom.js';
import { chainage, mm, num, pct } from './format.js';
import { PLOT_CONFIG, chainageAxis, plotText } from './charts.js';
import { errorBox } from './notices.js';
import { dateText, timeText } from './times.js';

/** A calendar date as given ("2026-12-01" stays that day in every zone); a date-time in the browser's zone. */
function dayText(value) {
  return typeof value === 'string' && /^\d{4}-\d{2}-\d{2}$/.test(value) ? value : dateText(value);
}

const P = () => window.Plotly;
const CH = ['vertical', 'lateral'];
const COLOUR = { vertical: '#1f5fa8', lateral: '#6a3fa0' };
const BAND = { vertical: 'rgba(31,95,168,0.22)', lateral: 'rgba(106,63,160,0.22)' };
const FLAG_COLOUR = '#c0392b';
const CANDIDATE_COLOUR = '#e08e0b';

function enc(s) { return encodeURIComponent(s); }

function lineBase(lineCode) { return `/api/v1/lines/${enc(lineCode)}`; }

function pValue(p) {
  if (p === null || p === undefined || !Number.isFinite(p)) return '–';
  return p < 1e-3 ? p.toExponential(1) : p.toFixed(3);
}

function runLink(id) {
  return id === null || id === undefined ? '–' : el('a', { href: `/runs/${enc(id)}` }, `#${id}`);
}

function flagRow(f) {
  return el('tr', { dataset: { flag: String(f.id), kind: f.kind } },
    el('td', { class: 'mono' }, f.kind === 'step_change' ? f.location : chainage(f.peak_m, 2)),
    el('td', {}, f.kind === 'step_change' ? 'step change' : f.channel),
    el('td', { class: 'num' }, mm(f.size_mm, 2, true)),
    el('td', { class: 'num' }, f.versine_size_mm === null ? '–' : mm(f.versine_size_mm, 2, true)),
    el('td', { class: 'num' }, f.z === null ? '–' : num(f.z, 1)),
    el('td', { class: 'num' }, pValue(f.p_value)),
    el('td', {}, el('span', { class: `chip ${f.significant ? 'urgent' : 'target'}` },
      f.significant ? 'significant' : 'candidate'),
      f.confirmed_by && f.confirmed_by.length ? el('span', { class: 'muted' }, ` confirmed by ${f.confirmed_by.map((x) => `#${x}`).join(', ')}`) : null),
    el('td', {}, f.kind === 'step_change'
      ? `${dayText(f.details && f.details.before)} → ${dayText(f.details && f.details.after)}` : runLink(f.run_id)));
}

/** Table of change flags (departures of a run from the fused state, step changes of a section). */
export function flagsTable(flags, id = 'condition-flags') {
  const cols = [{ label: 'Location (km+m)' }, { label: 'Channel' }, { label: 'Size', num: true, title: 'run minus fused state at the peak' },
    { label: '10 m versine', num: true }, { label: 'z', num: true }, { label: 'p', num: true, title: 'chance of so large a departure without a change (measured tail of single-run errors)' },
    { label: 'Significance' }, { label: 'Run / dates' }];
  const t = table(cols, id);
  if (!flags.length) t.tbody.appendChild(emptyRow(cols.length, 'No change flagged.'));
  for (const f of flags) t.tbody.appendChild(flagRow(f));
  return t.wrap;
}

function runsTable(runs, id) {
  const cols = [{ label: 'Run' }, { label: 'Recorded' }, { label: 'Status' }, { label: 'Weight V / L', num: true, title: 'mean share of the total weight where the run contributes (when it was added; refreshed by a recompute)' },
    { label: 'Warp offset / stretch', num: true, title: 'chainage correction from the registration: mean offset (m), stretch (m per km)' },
    { label: 'Reasons' }];
  const t = table(cols, id);
  if (!runs.length) t.tbody.appendChild(emptyRow(cols.length, 'No run.'));
  for (const r of runs) {
    const status = r.excluded ? 'excluded' : (!r.included.vertical || !r.included.lateral) ? 'partly excluded'
      : (Object.values(r.inflation || {}).some((v) => v > 1.5) ? 'down-weighted' : (r.checked ? 'included' : 'included (not checked)'));
    t.tbody.appendChild(el('tr', { dataset: { run: String(r.run_id), status } },
      el('td', {}, runLink(r.run_id)), el('td', {}, timeText(r.started_at)),
      el('td', {}, el('span', { class: `chip ${r.excluded ? 'urgent' : status === 'included' ? 'ok' : 'target'}` }, status)),
      el('td', { class: 'num' }, `${pct(r.weight_share.vertical)} / ${pct(r.weight_share.lateral)}`),
      el('td', { class: 'num' }, `${num(r.warp.offset_m, 2)} m / ${num(r.warp.stretch_m_per_km, 2)} m/km`),
      el('td', { class: 'reasons' }, (r.reasons || []).join('; ') || '–')));
  }
  return t.wrap;
}

// ------------------------------------------------------------------------------------------ lines page
/** The fused condition of a line for its card on the lines page (sections, excluded runs, flags). */
export function lineConditionBlock(line) {
  const box = el('div', { class: 'condition-block', id: `condition-${line.code}` },
    el('p', { class: 'muted' }, 'Loading the fused condition…'));
  api(`${lineBase(line.code)}/condition`).then((c) => {
    if (!c.available) {
      replace(box, el('p', { class: 'muted', id: `condition-none-${line.code}` },
        'No fused condition yet: it appears when the first analysed run of this line is in.'));
      return;
    }
    const cols = [{ label: 'Section' }, { label: 'Runs', num: true, title: 'median number of runs per point' },
      { label: 'Fused SD 200 m mean V / L (mm)', num: true }, { label: 'Peak versine V / L (mm)', num: true },
      { label: 'Peak at (km+m)', num: true }, { label: 'Changes', num: true }, { label: 'Step change' }];
    const t = table(cols, `condition-sections-${line.code}`);
    for (const s of c.sections) {
      const v = s.vertical || {};
      const l = s.lateral || {};
      const peak = Math.abs(v.peak_versine_mm ?? 0) >= Math.abs(l.peak_versine_mm ?? 0) ? v : l;
      t.tbody.appendChild(el('tr', { dataset: { section: s.code } },
        el('td', {}, el('a', { href: `/lines/${enc(line.code)}/sections/${enc(s.code)}` }, s.code)),
        el('td', { class: 'num' }, String(s.n_runs)),
        el('td', { class: 'num' }, `${num(v.mean_sd_mm, 2)} / ${num(l.mean_sd_mm, 2)}`),
        el('td', { class: 'num' }, `${num(v.peak_versine_mm, 1)} / ${num(l.peak_versine_mm, 1)}`),
        el('td', { class: 'num' }, peak.peak_m !== undefined ? chainage(peak.peak_m) : '–'),
        el('td', { class: 'num' }, String(s.n_flags)),
        el('td', {}, s.step_change ? `${dayText(s.step_change.details && s.step_change.details.after)} (p ${pValue(s.step_change.p_value)})` : '–')));
    }
    // excluded and down-weighted runs both carry a reason the engineer should see
    const flagged = c.runs.filter((r) => r.excluded || !r.included.vertical || !r.included.lateral
      || Object.values(r.inflation || {}).some((v) => v > 1.5));
    replace(box,
      el('div', { class: 'panel-head' }, el('h3', {}, 'Fused condition (all runs)'),
        el('span', { class: 'muted' }, `${c.n_runs} runs, ${c.n_excluded} excluded${c.stale ? ' · stale: runs were re-analysed since; recomputed tonight or on request' : ''} · ${c.speed_note}`),
        el('div', { class: 'actions' },
          el('a', { class: 'button', href: `${lineBase(line.code)}/condition/profile.csv`, download: '', id: `condition-csv-${line.code}` }, 'Fused CSV'),
          el('a', { class: 'button', href: `${lineBase(line.code)}/condition/forecast.csv`, download: '' }, 'Forecast CSV'))),
      t.wrap,
      flagged.length ? el('div', { class: 'excluded-runs' }, el('h4', {}, 'Excluded or down-weighted runs'), runsTable(flagged, `condition-flagged-${line.code}`)) : null,
      el('h4', {}, 'Change flags'), flagsTable(c.flags.filter((f) => f.significant || f.kind === 'step_change'), `condition-flags-${line.code}`));
  }).catch((err) => replace(box, errorBox('The fused condition could not be loaded.', err.message)));
  return box;
}

// ------------------------------------------------------------------------------------------ section page
function profileTraces(resp, flags) {
  const x = resp.distance_m;
  const traces = [];
  CH.forEach((ch, i) => {
    const c = resp.channels[ch];
    const axis = i === 0 ? 'y' : 'y2';
    const lo = c.value.map((v, k) => (v === null || c.sd[k] === null ? null : v - c.sd[k]));
    const hi = c.value.map((v, k) => (v === null || c.sd[k] === null ? null : v + c.sd[k]));
    traces.push({ x, y: lo, yaxis: axis, mode: 'lines', line: { width: 0 }, hoverinfo: 'skip', showlegend: false, legendgroup: ch });
    traces.push({ x, y: hi, yaxis: axis, mode: 'lines', line: { width: 0 }, fill: 'tonexty', fillcolor: BAND[ch],
      name: `${ch} ±1σ`, legendgroup: ch, hoverinfo: 'skip' });
    traces.push({ x, y: c.value, yaxis: axis, mode: 'lines', line: { color: COLOUR[ch], width: 1.4 }, name: `${ch} fused (mm)`,
      legendgroup: ch, customdata: c.n_runs, hovertemplate: `${ch} %{y:.2f} mm, %{customdata} runs<extra></extra>` });
    const fl = flags.filter((f) => f.kind === 'departure' && f.channel === ch && f.peak_m >= x[0] && f.peak_m <= x[x.length - 1]);
    if (fl.length) {
      traces.push({ x: fl.map((f) => f.peak_m), y: fl.map(() => 0), yaxis: axis, mode: 'markers', name: `${ch} change flags`,
        marker: { symbol: 'diamond', size: 10, color: fl.map((f) => (f.significant ? FLAG_COLOUR : CANDIDATE_COLOUR)) },
        text: fl.map((f) => plotText(`${chainage(f.peak_m, 2)}: ${f.size_mm.toFixed(2)} mm, p ${pValue(f.p_value)}${f.significant ? '' : ' (candidate)'}`)),
        hovertemplate: '%{text}<extra></extra>' });
    }
  });
  traces.push({ x, y: resp.channels.vertical.n_runs, yaxis: 'y3', mode: 'lines', line: { color: '#7a8391', width: 1, shape: 'hv' },
    name: 'runs contributing', hovertemplate: '%{y} runs<extra></extra>' });
  return traces;
}

async function drawFusedProfile(node, lineCode, sec, flags) {
  const resp = await api(`${lineBase(lineCode)}/condition/profile`, { params: { from_m: sec.start_m, to_m: sec.end_m, max_points: 3000 } });
  const layout = {
    font: { size: 11 }, margin: { l: 62, r: 14, t: 26, b: 40 }, showlegend: true,
    legend: { orientation: 'h', x: 0, y: 1.0, yanchor: 'bottom' }, hovermode: 'closest', dragmode: 'zoom',
    xaxis: chainageAxis(sec.start_m, sec.end_m),
    yaxis: { domain: [0.56, 1], title: { text: 'vertical (mm)' }, fixedrange: true, zeroline: true },
    yaxis2: { domain: [0.16, 0.52], title: { text: 'lateral (mm)' }, fixedrange: true, zeroline: true },
    yaxis3: { domain: [0, 0.12], title: { text: 'runs' }, fixedrange: true, rangemode: 'tozero' },
  };
  await P().newPlot(node, profileTraces(resp, flags), layout, PLOT_CONFIG);
  node.dataset.nPoints = String(resp.n_points);
}

function forecastText(ch, f) {
  if (!f) return `${ch}: –`;
  if (!f.trend) return `${ch}: ${f.reason || 'no trend'}`;
  const slope = f.trend.slope_per_year;
  const ci = f.trend.slope_per_year_90ci || [];
  const lvl = f.level ? `${f.level.name} ${num(f.level.limit_mm, 2)} mm` : 'no level';
  let when = f.reason || '';
  if (f.forecast) {
    const fc = f.forecast;
    when = fc.crossing_date ? `reaches ${lvl} on ${dayText(fc.crossing_date)} (90 %: ${dayText(fc.lower_date) || '–'} – ${fc.upper_date ? dayText(fc.upper_date) : 'not bounded'})`
      : `does not reach ${lvl} within the horizon`;
  }
  return `${ch}: ${slope >= 0 ? '+' : ''}${num(slope, 3)} mm/year (90 %: ${num(ci[0], 3)} – ${num(ci[1], 3)}); ${when}`;
}

async function drawForecast(node, detail) {
  const series = detail.series || [];
  const traces = [];
  const shapes = [];
  for (const ch of CH) {
    const pts = series.filter((s) => s[`${ch}_sd_mm`] !== null);
    if (!pts.length) continue;
    traces.push({ x: pts.map((s) => s.time), y: pts.map((s) => s[`${ch}_sd_mm`]), mode: 'markers', name: `${ch} fused SD 200 m`,
      marker: { color: COLOUR[ch], size: 7 }, error_y: { type: 'data', array: pts.map((s) => s[`${ch}_sd_sigma_mm`] || 0), visible: true, color: COLOUR[ch] } });
    const f = detail.forecast[ch];
    if (f && f.trend) {
      const tr = f.trend;
      const t0 = pts[0].time_days;
      let t1 = pts[pts.length - 1].time_days + 365;
      if (f.forecast && f.forecast.upper_days) t1 = Math.max(t1, f.forecast.upper_days);
      const ts = Array.from({ length: 30 }, (_, k) => t0 + ((t1 - t0) * k) / 29);
      const q = 1.645; // ~90 % two-sided for the band drawn
      const mean = ts.map((t) => tr.intercept + tr.slope_per_day * (t - tr.t0_days));
      const sd = ts.map((t) => Math.sqrt(Math.max(tr.cov[0][0] + 2 * (t - tr.t0_days) * tr.cov[0][1] + (t - tr.t0_days) ** 2 * tr.cov[1][1], 0)));
      const xs = ts.map((t) => new Date(t * 86400000).toISOString());
      traces.push({ x: xs, y: mean.map((m, k) => m - q * sd[k]), mode: 'lines', line: { width: 0 }, showlegend: false, hoverinfo: 'skip' });
      traces.push({ x: xs, y: mean.map((m, k) => m + q * sd[k]), mode: 'lines', line: { width: 0 }, fill: 'tonexty', fillcolor: BAND[ch], name: `${ch} trend 90 %`, hoverinfo: 'skip' });
      traces.push({ x: xs, y: mean, mode: 'lines', line: { color: COLOUR[ch], dash: 'dash' }, name: `${ch} trend` });
      if (f.level) {
        shapes.push({ type: 'line', xref: 'paper', x0: 0, x1: 1, y0: f.level.limit_mm, y1: f.level.limit_mm, line: { color: FLAG_COLOUR, width: 1, dash: 'dot' } });
      }
      if (f.forecast && f.forecast.crossing_date) {
        shapes.push({ type: 'line', yref: 'paper', y0: 0, y1: 1, x0: f.forecast.crossing_date, x1: f.forecast.crossing_date, line: { color: COLOUR[ch], width: 1 } });
      }
    }
  }
  if (!traces.length) {
    replace(node, el('p', { class: 'muted' }, 'No fused snapshot of this section yet.'));
    return;
  }
  await P().newPlot(node, traces, {
    font: { size: 11 }, margin: { l: 62, r: 14, t: 26, b: 40 }, showlegend: true, legend: { orientation: 'h', x: 0, y: 1.0, yanchor: 'bottom' },
    xaxis: { type: 'date', title: { text: 'date' } }, yaxis: { title: { text: 'fused SD 200 m (mm)' }, rangemode: 'tozero' }, shapes,
  }, PLOT_CONFIG);
}

function repeatabilityTable(rep) {
  const cols = [{ label: 'Channel' }, { label: 'Runs', num: true }, { label: 'RMS run − others (mm)', num: true, title: 'pooled over the runs' },
    { label: '95th pct |diff| (mm)', num: true }, { label: 'within 1/8 in', num: true, title: '3.175 mm: 49 CFR 213.333 between-run figure (6–60 m band here)' }];
  const t = table(cols, 'condition-repeatability');
  for (const ch of CH) {
    const r = rep[ch] || {};
    t.tbody.appendChild(el('tr', {}, el('td', {}, ch), el('td', { class: 'num' }, String((r.runs || []).length)),
      el('td', { class: 'num' }, num(r.pooled_rms_diff_mm, 3)), el('td', { class: 'num' }, num(r.p95_abs_diff_mm, 3)),
      el('td', { class: 'num' }, pct(r.within_eighth_inch))));
  }
  return t.wrap;
}

function eventsPanel(lineCode, sec, user, onChange) {
  const list = el('div', { id: 'maintenance-events' }, el('p', { class: 'muted' }, 'Loading…'));
  async function load() {
    const events = (await api(`${lineBase(lineCode)}/maintenance-events`)).filter((e) => e.start_m < sec.end_m && e.end_m > sec.start_m);
    const cols = [{ label: 'Date' }, { label: 'Kind' }, { label: 'Stretch (km+m)' }, { label: 'Note' }, { label: 'By' }, { label: '' }];
    const t = table(cols, 'maintenance-table');
    if (!events.length) t.tbody.appendChild(emptyRow(cols.length, 'No maintenance event recorded for this section.'));
    for (const e of events) {
      const del = hasRole(user, 'engineer') ? el('button', { type: 'button', class: 'small', dataset: { event: String(e.id) } }, 'Delete') : null;
      if (del) {
        del.addEventListener('click', async () => {
          del.disabled = true;
          try { await api(`${lineBase(lineCode)}/maintenance-events/${e.id}`, { method: 'DELETE' }); await load(); onChange(); } catch (err) { list.appendChild(errorBox('Could not delete the event.', err.message)); }
        });
      }
      t.tbody.appendChild(el('tr', {}, el('td', {}, dayText(e.performed_at)), el('td', {}, e.kind),
        el('td', {}, `${chainage(e.start_m)} – ${chainage(e.end_m)}`), el('td', {}, e.note || ''), el('td', {}, e.created_by || '–'), el('td', {}, del)));
    }
    replace(list, t.wrap);
  }
  const form = hasRole(user, 'engineer') ? el('form', { id: 'maintenance-form', class: 'inline-form' },
    el('label', { for: 'mev-date' }, 'Date'), el('input', { id: 'mev-date', type: 'date', required: true }),
    el('label', { for: 'mev-kind' }, 'Kind'), el('input', { id: 'mev-kind', type: 'text', value: 'tamping', maxlength: 50 }),
    el('label', { for: 'mev-note' }, 'Note'), el('input', { id: 'mev-note', type: 'text', maxlength: 2000 }),
    el('button', { type: 'submit', id: 'mev-add' }, 'Record event')) : null;
  const msg = el('div', { id: 'maintenance-message' });
  if (form) {
    form.addEventListener('submit', async (ev) => {
      ev.preventDefault();
      replace(msg);
      try {
        await api(`${lineBase(lineCode)}/maintenance-events`, { method: 'POST', json: {
          section_code: sec.code, performed_at: form.querySelector('#mev-date').value,
          kind: form.querySelector('#mev-kind').value || 'maintenance', note: form.querySelector('#mev-note').value || '' } });
        await load();
        onChange();
      } catch (err) { replace(msg, errorBox('The event was not recorded.', err.message)); }
    });
  }
  load().catch((err) => replace(list, errorBox('Maintenance events could not be loaded.', err.message)));
  return el('section', { class: 'panel', id: 'maintenance-panel' },
    el('div', { class: 'panel-head' }, el('h2', {}, 'Maintenance events'),
      el('span', { class: 'plot-note' }, 'runs recorded before an event no longer count in its stretch; the condition is recomputed')),
    list, form, msg);
}

/**
 * The section page's fused condition (shown first; the single-run view follows below it).
 * @param {HTMLElement} node container
 * @param {string} lineCode
 * @param {object} sec {code, start_m, end_m}
 * @param {object} user the logged-in user
 */
export async function mountSectionCondition(node, lineCode, sec, user) {
  replace(node, el('p', { class: 'muted' }, 'Loading the fused condition…'));
  let detail;
  try {
    detail = await api(`${lineBase(lineCode)}/condition/sections/${enc(sec.code)}`);
  } catch (err) {
    if (err.status === 404) {
      replace(node, el('section', { class: 'panel', id: 'condition-panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Fused condition (all runs)')),
        el('p', { class: 'muted', id: 'condition-none' }, 'No fused condition yet for this line.')));
      return;
    }
    replace(node, errorBox('The fused condition could not be loaded.', err.message));
    return;
  }
  const s = detail.section;
  const plot = el('div', { class: 'plot plot-profile', id: 'condition-profile-plot' });
  const fplot = el('div', { class: 'plot plot-history', id: 'condition-forecast-plot' });
  const contributing = detail.runs.filter((r) => !r.excluded);
  const excluded = detail.runs.filter((r) => r.excluded || !r.included.vertical || !r.included.lateral);
  replace(node,
    el('section', { class: 'panel', id: 'condition-panel' },
      el('div', { class: 'panel-head' }, el('h2', {}, 'Fused condition (all runs)'),
        el('span', { class: 'muted', id: 'condition-facts' }, `${contributing.length} contributing, ${excluded.length} excluded · median ${s.n_runs} runs per point · fused SD 200 m V ${num(s.vertical && s.vertical.mean_sd_mm, 2)} / L ${num(s.lateral && s.lateral.mean_sd_mm, 2)} mm`),
        el('div', { class: 'actions' }, el('a', { class: 'button', href: `${lineBase(lineCode)}/condition/profile.csv?from_m=${s.start_m}&to_m=${s.end_m}`, download: '', id: 'condition-csv' }, 'Fused CSV (section)'))),
      el('span', { class: 'plot-note' }, 'band = ±1σ of the fused value at that chainage (profile and chainage uncertainty); ◆ change flags (red significant, orange candidates)'),
      plot),
    el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Change flags'),
      el('span', { class: 'muted' }, `${detail.flags.filter((f) => f.significant).length} significant`)), flagsTable(detail.flags)),
    el('div', { class: 'grid-2' },
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Trend and forecast'),
        el('a', { class: 'button', href: `${lineBase(lineCode)}/condition/forecast.csv`, download: '' }, 'Forecast CSV')),
        fplot, el('div', { id: 'forecast-text' }, CH.map((ch) => el('p', { class: 'plot-note' }, forecastText(ch, detail.forecast[ch])))),
        detail.epoch_start ? el('p', { class: 'muted' }, `series since the maintenance event of ${dayText(detail.epoch_start)}`) : null),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Repeatability')), repeatabilityTable(detail.repeatability))),
    el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Runs in the fusion'),
      el('span', { class: 'muted' }, 'weights from each run\'s uncertainty; runs that disagree with the others are excluded with the reason')),
    runsTable(detail.runs, 'condition-runs')),
    eventsPanel(lineCode, sec, user, () => mountSectionCondition(node, lineCode, sec, user)),
    el('h2', { class: 'single-run-head' }, 'Single run'));
  await Promise.all([drawFusedProfile(plot, lineCode, sec, detail.flags), drawForecast(fplot, detail)]);
}

// ------------------------------------------------------------------------------------------ run page
/** The run's part in its line's fused condition (included or excluded with the reasons, flags). */
export function runConditionBlock(runId) {
  const box = el('section', { class: 'panel', id: 'run-condition' }, el('div', { class: 'panel-head' }, el('h2', {}, 'In the fused condition')),
    el('p', { class: 'muted' }, 'Loading…'));
  api(`/api/v1/runs/${enc(runId)}/condition`).then((c) => {
    const head = el('div', { class: 'panel-head' }, el('h2', {}, 'In the fused condition'));
    if (!c.fused || !c.decision) {
      replace(box, head, el('p', { class: 'muted', id: 'run-condition-none' }, c.line_code
        ? 'This run is not (yet) in the fused condition of its line.' : 'This run is not placed on a line.'));
      return;
    }
    const d = c.decision;
    replace(box, head, runsTable([d], 'run-condition-decision'),
      el('h3', {}, 'Changes this run showed against the others'), flagsTable(c.flags, 'run-condition-flags'));
  }).catch((err) => replace(box, errorBox('The fused condition could not be loaded.', err.message)));
  return box;
}
