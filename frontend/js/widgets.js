// Building blocks shared by the section, run, runs and upload pages.

import { el, table, emptyRow } from './dom.js';
import { chainage, mm, length, num, pct } from './format.js';
import { chip, kindLabel, severity, statusLabel, STAGES, STAGE_LABELS, STAGE_HELP } from './levels.js';
import { duration, timeEl } from './times.js';

/** A definition list of key facts: [[label, value|Node], ...]; empty values are skipped. */
export function facts(pairs, id) {
  return el('dl', { class: 'facts', id }, pairs.filter(([, v]) => v !== undefined && v !== null && v !== '').map(([k, v]) =>
    el('div', {}, el('dt', {}, k), el('dd', {}, v))));
}

/**
 * Whether a run's results were checked against tolerance levels, and why not.
 * @param {object} run RunSummary
 * @param {object} tol parsed tolerance table of the run's line (levels.parseTolerances)
 * @param {number} [nExceedances] exceedances stored with the result (then it was checked)
 * @returns {{checked: boolean, reason: string}}
 */
export function checkState(run, tol, nExceedances = 0) {
  // Exceedances were judged against the levels the line had when the run was analysed.
  if (nExceedances > 0) return { checked: true, short: '', reason: '' };
  if (!run.line) {
    return { checked: false, short: 'the run is not on a line',
      reason: 'Not checked: this run is not on a line, so no tolerance levels apply. Upload it with its line to check it.' };
  }
  if (!tol || !tol.flat.length) {
    return { checked: false, short: `line ${run.line} has no tolerance table`,
      reason: `Not checked: line ${run.line} has no tolerance table. An engineer can add one to the line's definition.` };
  }
  return { checked: true, short: '', reason: '' };
}

/**
 * Exceedance table (level, channel, quantity, peak chainage, peak, threshold, start–end, length, section).
 * Clicking a row calls `onPick(exc)` (the pages zoom the charts there). With `opts.checked === false`
 * the table says that nothing was checked (and why) instead of "no exceedance".
 */
export function exceedanceTable(list, order, onPick, opts = {}) {
  const cols = [
    { label: 'Level' }, { label: 'Channel' }, { label: 'Quantity' },
    { label: 'Peak at (km+m)', num: true }, { label: 'Peak (mm)', num: true }, { label: 'Threshold (mm)', num: true },
    { label: 'From – to (km+m)', num: true }, { label: 'Length (m)', num: true },
  ];
  if (opts.showSection) cols.push({ label: 'Section' });
  if (opts.checked === false && !list.length) {
    return el('p', { class: 'muted', id: opts.id || 'exceedance-table', dataset: { state: 'not-checked' } }, opts.reason);
  }
  const t = table(cols, opts.id || 'exceedance-table');
  const rows = [...list].sort((a, b) => severity(b.level, order) - severity(a.level, order) || Math.abs(b.peak_mm) - Math.abs(a.peak_mm));
  if (!rows.length) {
    t.tbody.appendChild(emptyRow(cols.length, 'No exceedance of any tolerance level.'));
    t.tbody.lastChild.dataset.state = 'none';
  }
  const limit = opts.limit ?? 25;
  rows.forEach((e, i) => {
    const go = el('a', { href: `#at=${e.peak_m.toFixed(1)}`, class: 'mono', title: 'show in the charts' }, chainage(e.peak_m));
    const tr = el('tr', { class: `clickable${i >= limit ? ' hidden extra' : ''}`, dataset: { peak: String(e.peak_m), level: e.level, channel: e.channel } },
      el('td', {}, chip(e.level, { order })),
      el('td', {}, e.channel),
      el('td', { class: 'nowrap', title: e.kind }, kindLabel(e.kind)),
      el('td', { class: 'num' }, go),
      el('td', { class: 'num' }, num(e.peak_mm, 1)),
      el('td', { class: 'num' }, `±${num(e.threshold_mm, 1)}`),
      el('td', { class: 'num' }, `${chainage(e.start_m)} – ${chainage(e.end_m)}`),
      el('td', { class: 'num' }, num(e.length_m ?? (e.end_m - e.start_m), 1)),
      opts.showSection ? el('td', {}, e.section || '–') : null);
    tr.addEventListener('click', (ev) => {
      ev.preventDefault();
      for (const other of t.tbody.querySelectorAll('tr.selected')) other.classList.remove('selected');
      tr.classList.add('selected');
      history.replaceState(null, '', `#at=${e.peak_m.toFixed(1)}`);
      onPick(e);
    });
    t.tbody.appendChild(tr);
  });
  if (rows.length > limit) {
    // Long lists (a noisy run against tight levels) show the most severe first and fold the rest.
    const more = el('button', { type: 'button', class: 'show-all' }, `Show all ${rows.length} (${rows.length - limit} more, less severe)`);
    more.addEventListener('click', () => {
      for (const tr of t.tbody.querySelectorAll('tr.extra')) tr.classList.remove('hidden');
      more.remove();
    });
    t.wrap.appendChild(more);
  }
  return t.wrap;
}

/** The count beside an exceedance panel's title: "3 in this section", or "not checked". */
export function exceedanceCount(n, where, state) {
  return el('span', { class: 'muted', id: 'exceedance-count', dataset: { checked: String(state.checked) } },
    state.checked ? `${n} in this ${where}${n ? ' · click a row to show it in the charts' : ''}` : 'not checked');
}

/** Reference scores table: channel, RMSD %, CC, RMSE mm, samples. */
export function scoresTable(scores) {
  const t = table([{ label: 'Channel' }, { label: 'RMSD (%)', num: true }, { label: 'CC', num: true },
    { label: 'RMSE (mm)', num: true }, { label: 'Samples', num: true }], 'scores-table');
  const channels = scores ? Object.keys(scores).filter((k) => scores[k] && typeof scores[k] === 'object') : [];
  if (!channels.length) t.tbody.appendChild(emptyRow(5, 'No scores.'));
  for (const ch of channels) {
    const s = scores[ch];
    t.tbody.appendChild(el('tr', {},
      el('td', {}, ch), el('td', { class: 'num' }, num(s.rmsd_pct, 1)), el('td', { class: 'num' }, num(s.cc, 3)),
      el('td', { class: 'num' }, num(s.rmse_mm, 2)), el('td', { class: 'num' }, s.n ?? '–')));
  }
  return t.wrap;
}

/** Max of the 200 m SD segments of a section result per channel. */
export function sdMax(result) {
  const out = { vertical: null, lateral: null };
  for (const seg of (result && result.sd_200m) || []) {
    for (const ch of ['vertical', 'lateral']) {
      const v = seg[`${ch}_sd_mm`];
      if (v !== null && v !== undefined && (out[ch] === null || v > out[ch])) out[ch] = v;
    }
  }
  return out;
}

/** Condition facts of one section result; `state` from checkState. */
export function sectionFacts(result, order, state = { checked: true }) {
  const sd = sdMax(result);
  const fra = result.fra_class || {};
  const mv = result.max_abs_versine_mm || {};
  const n = (result.exceedances || []).length;
  return facts([
    ['Condition', state.checked ? chip(result.worst_level, { order }) : el('span', { class: 'chip' }, 'not checked')],
    ['Largest 200 m SD V / L', `${mm(sd.vertical, 2)} / ${mm(sd.lateral, 2)}`],
    ['FRA class V / L', `${fra.vertical ?? '–'} / ${fra.lateral ?? '–'}`],
    ['Largest |10 m versine| V / L', `${mm(mv.vertical)} / ${mm(mv.lateral)}`],
    ['Exceedances', state.checked ? String(n) : 'not checked'],
    ['Covered', `${length(result.covered_m)} of ${length(result.end_m - result.start_m)}`],
  ], 'section-facts');
}

/** Per-section table of one run (links to the section pages when the run is on a line). */
export function runSectionsTable(sections, lineCode, order, stationName = (c) => c, emptyText = 'The run covers no section of its line.') {
  const t = table([{ label: 'Section' }, { label: 'Chainage (km+m)', num: true }, { label: 'Condition' },
    { label: 'Largest 200 m SD V / L (mm)', num: true }, { label: 'FRA class V / L', num: true },
    { label: 'Largest |versine| V / L (mm)', num: true }, { label: 'Exceedances', num: true }, { label: 'Covered', num: true }],
  'run-sections-table');
  if (!sections.length) t.tbody.appendChild(emptyRow(8, emptyText));
  for (const s of sections) {
    const sd = sdMax(s);
    const fra = s.fra_class || {};
    const mv = s.max_abs_versine_mm || {};
    const name = `${stationName(s.from_station)} → ${stationName(s.to_station)}`;
    t.tbody.appendChild(el('tr', {},
      el('td', { class: 'nowrap' }, lineCode ? el('a', { href: `/lines/${encodeURIComponent(lineCode)}/sections/${encodeURIComponent(s.code)}` }, name) : name),
      el('td', { class: 'num' }, `${chainage(s.start_m)} – ${chainage(s.end_m)}`),
      el('td', {}, chip(s.worst_level, { order })),
      el('td', { class: 'num' }, `${num(sd.vertical, 2)} / ${num(sd.lateral, 2)}`),
      el('td', { class: 'num' }, `${fra.vertical ?? '–'} / ${fra.lateral ?? '–'}`),
      el('td', { class: 'num' }, `${num(mv.vertical, 1)} / ${num(mv.lateral, 1)}`),
      el('td', { class: 'num' }, String((s.exceedances || []).length)),
      el('td', { class: 'num' }, length(s.covered_m))));
  }
  return t.wrap;
}

// ------------------------------------------------------------------ exports (the service's CSV files)

/** Download links of a whole run (CSV files made by the service). */
export function exportLinks(runId) {
  const base = `/api/v1/runs/${encodeURIComponent(runId)}`;
  return el('div', { class: 'actions', id: 'exports' },
    el('a', { class: 'button', id: 'export-profile', href: `${base}/profile.csv`, download: '' }, 'Profile CSV'),
    el('a', { class: 'button', id: 'export-exceedances', href: `${base}/exceedances.csv`, download: '' }, 'Exceedance CSV'));
}

/** Export links of a section: the service's CSVs for the section's chainage range, and for the whole run. */
export function sectionExports(runId, sec) {
  const base = `/api/v1/runs/${encodeURIComponent(runId)}`;
  const q = new URLSearchParams({ from_m: String(sec.start_m), to_m: String(sec.end_m) });
  const link = (id, href, label, title) => el('a', { class: 'button', id, href, download: '', title }, label);
  return el('div', { class: 'actions', id: 'exports' },
    link('export-section-profile', `${base}/profile.csv?${q}`, 'Profile CSV (section)', `${chainage(sec.start_m)} – ${chainage(sec.end_m)}, 0.25 m`),
    link('export-section-exceedances', `${base}/exceedances.csv?section=${encodeURIComponent(sec.code)}`, 'Exceedance CSV (section)', `section ${sec.code}`),
    link('export-profile', `${base}/profile.csv`, 'Profile CSV (run)', 'the whole run'),
    link('export-exceedances', `${base}/exceedances.csv`, 'Exceedance CSV (run)', 'the whole run'));
}

// ------------------------------------------------------------------ progress

/**
 * An accessible progress bar (role=progressbar with name, value and value text).
 * @param {object} o {id, label (accessible name), frac 0..1, text (value text), state (queued|running|done|failed)}
 * @returns {HTMLElement} the bar; update it with setProgress
 */
export function progressBar(o) {
  const fill = el('div', { class: 'fill' });
  const bar = el('div', { class: 'progress', id: o.id, role: 'progressbar', 'aria-label': o.label,
    'aria-valuemin': 0, 'aria-valuemax': 100 }, fill);
  setProgress(bar, o.frac || 0, o.text || '', o.state);
  return bar;
}

/** Update a bar made by progressBar. */
export function setProgress(bar, frac, text, state) {
  const f = Math.max(0, Math.min(1, Number.isFinite(frac) ? frac : 0));
  bar.firstChild.style.width = `${Math.round(f * 100)}%`;
  bar.className = `progress ${state || ''}`;
  bar.setAttribute('aria-valuenow', String(Math.round(f * 100)));
  bar.setAttribute('aria-valuetext', text || `${Math.round(f * 100)} %`);
}

/** What a run's state means in words: "filtering · 45 %", "waiting for a worker", "done", "failed". */
export function runStateText(run) {
  const frac = run.status === 'done' ? 1 : Math.max(0, Math.min(1, run.progress || 0));
  if (run.status === 'running') return `${statusLabel('running', run.stage)} · ${pct(frac)}`;
  if (run.status === 'queued') return 'queued: waiting for a worker';
  return statusLabel(run.status);
}

/** Progress bar + label for a run summary (runs list, run page). */
export function runProgress(run) {
  const frac = run.status === 'done' ? 1 : run.progress || 0;
  const text = runStateText(run);
  return el('div', { class: 'run-progress' },
    progressBar({ label: `analysis of run #${run.id}`, frac, text, state: run.status }),
    el('div', { class: 'progress-label' }, text));
}

/**
 * The analysis stages of a run as a list: each passed, current or pending; after the analysis, each
 * stage's time (analysis.timings_s). Quick analyses pass stages between two polls: the list still
 * shows every stage the run went through.
 * @param {object} run RunSummary (+ analysis)
 * @param {object} [o] {queuedForS: seconds the run has been waiting}
 */
export function stageList(run, o = {}) {
  const timings = (run.analysis && run.analysis.timings_s) || {};
  const current = run.status === 'running' ? STAGES.indexOf(run.stage) : -1;
  const doneAll = run.status === 'done';
  const failedAt = run.status === 'failed' ? Math.max(0, STAGES.indexOf(run.stage)) : -1;
  const items = [];
  const queuedState = run.status === 'queued' ? 'current' : 'passed';
  items.push(el('li', { class: `stage ${queuedState}`, dataset: { stage: 'queued', state: queuedState }, 'aria-current': queuedState === 'current' ? 'step' : null },
    el('span', { class: 'stage-name' }, 'queued'),
    el('span', { class: 'stage-help' }, queuedState === 'current'
      ? `waiting for a worker${o.queuedForS ? ` · ${duration(o.queuedForS)}` : ''}` : 'taken by a worker')));
  STAGES.forEach((stage, i) => {
    let state = 'pending';
    if (doneAll || (current >= 0 && i < current) || (failedAt >= 0 && i < failedAt)) state = 'passed';
    else if (i === current) state = 'current';
    else if (i === failedAt) state = 'failed';
    const t = timings[stage];
    items.push(el('li', { class: `stage ${state}`, dataset: { stage, state }, 'aria-current': state === 'current' ? 'step' : null },
      el('span', { class: 'stage-name' }, STAGE_LABELS[stage]),
      el('span', { class: 'stage-help' }, STAGE_HELP[stage]),
      state === 'passed' && Number.isFinite(t) ? el('span', { class: 'stage-time' }, duration(t)) : null));
  });
  const endState = doneAll ? 'passed' : run.status === 'failed' ? 'failed' : 'pending';
  items.push(el('li', { class: `stage ${endState}`, dataset: { stage: 'done', state: endState } },
    el('span', { class: 'stage-name' }, run.status === 'failed' ? 'failed' : 'done')));
  return el('ol', { class: 'stages', id: o.id || 'stage-list', 'aria-label': `analysis stages of run #${run.id}` }, items);
}

// ------------------------------------------------------------------ tolerances and run summary

/** One line naming the line's tolerance table; illustrative (demo) tables are flagged as such. */
export function toleranceNote(tol, state) {
  if (state && !state.checked) return el('span', { class: 'plot-note tolerance-note' }, `no tolerance levels checked: ${state.short}`);
  if (!tol || !tol.flat.length) return el('span', { class: 'plot-note tolerance-note' }, 'no tolerance table for this line');
  return el('span', { class: 'plot-note tolerance-note', title: [tol.source, tol.notes].filter(Boolean).join('\n') },
    `tolerances: ${tol.name || 'line table'}`,
    tol.illustrative ? el('strong', { class: 'illustrative' }, ' · ILLUSTRATIVE values, not a standard') : null);
}

function sign(v, decimals, unit) {
  if (!Number.isFinite(v)) return '–';
  return `${v > 0 ? '+' : v < 0 ? '−' : ''}${Math.abs(v).toFixed(decimals)}\u00a0${unit}`;
}

const SPEED_SOURCES = { speed_mps: 'GNSS speed column', position: 'GNSS positions', gnss_position: 'GNSS positions' };
const CONVENTIONS = { ios: 'iOS (−specific force)', android: 'Android (+specific force)' };

/**
 * The analysis summary of a run in words and units, grouped: what was analysed, the recording,
 * distance and orientation, placement on the line, whole-run 200 m SD, processing. Fields the
 * analysis did not report are left out; everything it reported is in the expandable JSON below.
 * @param {object} run GET /api/v1/runs/{id}
 * @param {(code:string)=>string} stationName
 */
export function runSummaryPanel(run, stationName = (c) => c) {
  const s = run.summary || {};
  const ing = s.ingest || {};
  const ori = ing.orientation || {};
  const opt = s.options || (run.analysis && run.analysis.parameters) || {};
  const place = Array.isArray(s.placement) ? s.placement[0] : null;
  const sd = s.sd_200m_run || {};
  const align = s.reference_alignment || null;
  const timings = (run.analysis && run.analysis.timings_s) || s.timings_s || {};
  const total = Object.values(timings).reduce((a, v) => a + (Number(v) || 0), 0);
  const slowest = Object.entries(timings).sort((x, y) => Number(y[1]) - Number(x[1]))[0];
  const spanM = Number.isFinite(run.length_km) ? run.length_km * 1000 : null;
  const stops = Array.isArray(ing.stops) ? ing.stops : [];
  const groups = [];
  groups.push(['Analysed', [
    ['Analysed length', Number.isFinite(s.length_m)
      ? `${length(s.length_m)}${spanM ? ` of ${length(spanM)} from first to last result` : ''}` : null],
    ['Not analysed', Number.isFinite(s.length_m) && spanM && spanM - s.length_m > 1
      ? `stops, slow running${Number.isFinite(opt.edge_trim_m) ? `, ${opt.edge_trim_m}\u00a0m at each stretch end` : ''}` : null],
    ['Stretches', Number.isFinite(s.n_pieces) ? (s.n_pieces === 1 ? '1, continuous' : `${s.n_pieces}, split by gaps in the log`) : null],
    ['Direction', s.direction ? `${s.direction}${s.direction === 'up' ? ' (increasing chainage)' : s.direction === 'down' ? ' (decreasing chainage)' : ''}` : null],
  ]]);
  groups.push(['Recording', [
    ['Duration', Number.isFinite(ing.duration_s) ? duration(ing.duration_s) : null],
    ['Samples', Number.isFinite(ing.n_rows) ? `${ing.n_rows.toLocaleString('en')} at ${num(ing.fs_in_hz ?? ing.fs_hz, 0)} Hz` : null],
    ['GNSS fixes', Number.isFinite(ing.n_fix) ? `${ing.n_fix}${Array.isArray(ing.gnss_outages) ? `, ${ing.gnss_outages.length} outage${ing.gnss_outages.length === 1 ? '' : 's'}` : ''}` : null],
    ['Stops', Array.isArray(ing.stops) ? (stops.length ? `${stops.length}, ${duration(stops.reduce((a, t) => a + (t.t1_s - t.t0_s), 0))} in all` : 'none') : null],
    ['Moving', Number.isFinite(ing.moving_fraction) ? `${pct(ing.moving_fraction)} of the time` : null],
    ['Top speed', Number.isFinite(ing.max_speed_mps) ? `${(ing.max_speed_mps * 3.6).toFixed(0)} km/h` : null],
  ]]);
  groups.push(['Distance and sensor', [
    ['Distance travelled', Number.isFinite(ing.distance_total_m) ? length(ing.distance_total_m) : null],
    ['Distance uncertainty (1σ)', Number.isFinite(ing.distance_sigma_end_m)
      ? `${num(ing.distance_sigma_end_m, 1)} m at the end${Number.isFinite(ing.distance_sigma_per_km_m) ? ` (${num(ing.distance_sigma_per_km_m, 2)} m per km)` : ''}` : null],
    ['Speed from', ing.speed_source ? SPEED_SOURCES[ing.speed_source] || String(ing.speed_source).replace(/_/g, ' ') : null],
    ['Accelerometer', ori.convention ? `${CONVENTIONS[ori.convention] || ori.convention}, ${ori.convention_inferred ? 'inferred from gravity' : 'as in the metadata'}` : null],
    ['Mounting tilt', Number.isFinite(ori.tilt_deg) ? `${num(ori.tilt_deg, 2)}° (roll ${num(ori.tilt_roll_deg, 2)}°, pitch ${num(ori.tilt_pitch_deg, 2)}°)` : null],
  ]]);
  if (place || s.referenced !== undefined) {
    groups.push(['Placement on the line', [
      ['Placed', !run.line ? 'not on a line: results are on the distance travelled'
        : s.referenced ? `yes: results are on the chainage of ${run.line}` : `no: ${run.line} could not be matched; results are on the distance travelled`],
      ['Method', place && place.method ? place.method : null],
      ['Stations matched', place && Array.isArray(place.matched_stations) && place.matched_stations.length
        ? place.matched_stations.map(stationName).join(', ') : null],
      ['Chainage offset', place && Number.isFinite(place.offset_m) ? sign(place.offset_m, 2, 'm') : null],
      ['Distance scale', place && Number.isFinite(place.scale) ? `${place.scale.toFixed(5)} (${sign((place.scale - 1) * 100, 3, '%')})` : null],
      ['Chainage uncertainty (1σ)', place && Number.isFinite(place.chainage_sigma_median_m)
        ? `${num(place.chainage_sigma_median_m, 2)} m median, ${num(place.chainage_sigma_max_m, 2)} m max` : null],
      ['Aligned to the reference', align ? (align.applied
        ? `yes, shifts ${num(align.shift_rms_m, 2)} m RMS, ${num(align.shift_max_m, 2)} m max (${align.n_used ?? '?'} windows)` : 'no') : null],
    ]]);
  }
  groups.push(['Whole-run 200 m SD', [
    ['Vertical', Number.isFinite(sd.vertical_max_sd_mm) ? `largest ${mm(sd.vertical_max_sd_mm, 2)}, mean ${mm(sd.vertical_mean_sd_mm, 2)}` : null],
    ['Lateral', Number.isFinite(sd.lateral_max_sd_mm) ? `largest ${mm(sd.lateral_max_sd_mm, 2)}, mean ${mm(sd.lateral_mean_sd_mm, 2)}` : null],
  ]]);
  const a = run.analysis || {};
  groups.push(['Processing', [
    ['Vehicle model', s.vehicle || opt.vehicle ? `${s.vehicle || opt.vehicle}${opt.model ? `, ${opt.model}` : ''}` : null],
    ['Filter', opt.formulation ? `approach (${opt.formulation})${opt.method ? `, ${opt.method}` : ''}` : null],
    ['Band', Array.isArray(opt.band_m) ? `${opt.band_m[0]}–${opt.band_m[1]} m wavelength` : null],
    ['Algorithm', s.algorithm_version || a.algorithm_version || null],
    ['Analysis time', total > 0 ? el('span', { title: Object.entries(timings).map(([k, v]) => `${STAGE_LABELS[k] || k} ${duration(Number(v))}`).join(', ') },
      `${duration(total)}${slowest ? `, most of it ${STAGE_LABELS[slowest[0]] || slowest[0]} (${duration(Number(slowest[1]))})` : ''}`) : null],
    ['Analysed at', a.finished_at ? timeEl(a.finished_at) : null],
    ['Trigger', a.trigger || null],
  ]]);
  const shown = groups.map(([title, pairs]) => [title, pairs.filter(([, v]) => v !== null && v !== undefined && v !== '')])
    .filter(([, pairs]) => pairs.length);
  return el('div', { id: 'run-summary', class: 'summary-groups' },
    shown.map(([title, pairs]) => el('section', { class: 'summary-group' }, el('h3', {}, title), facts(pairs))),
    el('details', { class: 'summary-raw' }, el('summary', {}, 'All analysis details (JSON, as the API sends them)'),
      el('pre', { class: 'mono' }, JSON.stringify(s, null, 1))));
}
