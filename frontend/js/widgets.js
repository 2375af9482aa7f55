// Building blocks shared by the section and run pages.

import { el, table, emptyRow } from './dom.js';
import { chainage, mm, length, num } from './format.js';
import { chip, statusLabel, severity } from './levels.js';

/** A definition list of key facts: [[label, value|Node], ...]; empty values are skipped. */
export function facts(pairs, id) {
  return el('dl', { class: 'facts', id }, pairs.filter(([, v]) => v !== undefined && v !== null && v !== '').map(([k, v]) =>
    el('div', {}, el('dt', {}, k), el('dd', {}, v))));
}

/**
 * Exceedance table (level, channel, quantity, peak chainage, peak, threshold, start–end, length, section).
 * Clicking a row calls `onPick(exc)` (the pages zoom the charts there).
 */
export function exceedanceTable(list, order, onPick, opts = {}) {
  const cols = [
    { label: 'Level' }, { label: 'Channel' }, { label: 'Quantity' },
    { label: 'Peak at (km+m)', num: true }, { label: 'Peak (mm)', num: true }, { label: 'Threshold (mm)', num: true },
    { label: 'From – to (km+m)', num: true }, { label: 'Length (m)', num: true },
  ];
  if (opts.showSection) cols.push({ label: 'Section' });
  const t = table(cols, opts.id || 'exceedance-table');
  const rows = [...list].sort((a, b) => severity(b.level, order) - severity(a.level, order) || Math.abs(b.peak_mm) - Math.abs(a.peak_mm));
  if (!rows.length) t.tbody.appendChild(emptyRow(cols.length, 'No exceedance of any tolerance level.'));
  const limit = opts.limit ?? 25;
  rows.forEach((e, i) => {
    const go = el('a', { href: `#at=${e.peak_m.toFixed(1)}`, class: 'mono', title: 'show in the charts' }, chainage(e.peak_m));
    const tr = el('tr', { class: `clickable${i >= limit ? ' hidden extra' : ''}`, dataset: { peak: String(e.peak_m), level: e.level, channel: e.channel } },
      el('td', {}, chip(e.level, { order })),
      el('td', {}, e.channel),
      el('td', {}, e.kind),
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

/** Condition facts of one section result. */
export function sectionFacts(result, order) {
  const sd = sdMax(result);
  const fra = result.fra_class || {};
  const mv = result.max_abs_versine_mm || {};
  return facts([
    ['Condition', chip(result.worst_level, { order })],
    ['SD 200 m max, vertical', mm(sd.vertical, 2)],
    ['SD 200 m max, lateral', mm(sd.lateral, 2)],
    ['FRA class V / L', `${fra.vertical ?? '–'} / ${fra.lateral ?? '–'}`],
    ['Max |versine| V / L', `${mm(mv.vertical)} / ${mm(mv.lateral)}`],
    ['Exceedances', String((result.exceedances || []).length)],
    ['Covered', `${length(result.covered_m)} of ${length(result.end_m - result.start_m)}`],
  ], 'section-facts');
}

/** Per-section table of one run (links to the section pages when the run is on a line). */
export function runSectionsTable(sections, lineCode, order, stationName = (c) => c) {
  const t = table([{ label: 'Section' }, { label: 'Chainage (km+m)', num: true }, { label: 'Condition' },
    { label: 'SD 200 m max V / L (mm)', num: true }, { label: 'FRA class V / L', num: true },
    { label: 'Max |versine| V / L (mm)', num: true }, { label: 'Exceedances', num: true }, { label: 'Covered', num: true }],
  'run-sections-table');
  if (!sections.length) t.tbody.appendChild(emptyRow(8, 'The run was not placed on a line, or covers no section.'));
  for (const s of sections) {
    const sd = sdMax(s);
    const fra = s.fra_class || {};
    const mv = s.max_abs_versine_mm || {};
    const name = `${stationName(s.from_station)} → ${stationName(s.to_station)}`;
    t.tbody.appendChild(el('tr', {},
      el('td', {}, lineCode ? el('a', { href: `/lines/${encodeURIComponent(lineCode)}/sections/${encodeURIComponent(s.code)}` }, name) : name),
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

/** Download links of a whole run (CSV files made by the service). */
export function exportLinks(runId) {
  const base = `/api/v1/runs/${encodeURIComponent(runId)}`;
  return el('div', { class: 'actions', id: 'exports' },
    el('a', { class: 'button', id: 'export-profile', href: `${base}/profile.csv`, download: '' }, 'Profile CSV'),
    el('a', { class: 'button', id: 'export-exceedances', href: `${base}/exceedances.csv`, download: '' }, 'Exceedance CSV'));
}

/** Progress bar + label for a run summary. */
export function runProgress(run) {
  const frac = run.status === 'done' ? 1 : Math.max(0, Math.min(1, run.progress || 0));
  const bar = el('div', { class: `progress ${run.status}`, role: 'progressbar', 'aria-valuemin': 0, 'aria-valuemax': 100,
    'aria-valuenow': Math.round(frac * 100) }, el('div', { style: { width: `${(frac * 100).toFixed(0)}%` } }));
  const label = run.status === 'running' ? `${statusLabel('running', run.stage)} · ${Math.round(frac * 100)} %`
    : run.status === 'queued' ? 'waiting for a worker' : run.status === 'done' ? 'done' : run.status === 'failed' ? 'failed' : '';
  return el('div', { class: 'run-progress' }, bar, el('div', { class: 'progress-label' }, label));
}


/** One line naming the line's tolerance table; illustrative (demo) tables are flagged as such. */
export function toleranceNote(tol) {
  if (!tol || !tol.flat.length) return el('span', { class: 'plot-note tolerance-note' }, 'no tolerance table for this line');
  return el('span', { class: 'plot-note tolerance-note', title: [tol.source, tol.notes].filter(Boolean).join('\n') },
    `tolerances: ${tol.name || 'line table'}`,
    tol.illustrative ? el('strong', { class: 'illustrative', style: { color: '#b71c1c' } }, ' · ILLUSTRATIVE values, not a standard') : null);
}

// ------------------------------------------------------------------ section exports (built in the browser)

/** Columns of the spec's section-3 profile CSV (the same order as GET /runs/{id}/profile.csv). */
export const PROFILE_CSV_COLUMNS = ['distance_m', 'speed_kmh', 'vertical_mm', 'lateral_mm', 'vertical_versine_mm', 'lateral_versine_mm'];
/** Columns of GET /runs/{id}/exceedances.csv. */
export const EXCEEDANCE_CSV_COLUMNS = ['channel', 'kind', 'level', 'threshold_mm', 'start_m', 'end_m', 'peak_m', 'peak_mm', 'length_m', 'section'];

function csvCell(v, decimals) {
  if (v === null || v === undefined || (typeof v === 'number' && !Number.isFinite(v))) return ''; // empty, never zero
  if (typeof v === 'number') return decimals === undefined ? String(v) : v.toFixed(decimals);
  const s = String(v);
  return /[",\n\r]/.test(s) ? `"${s.replace(/"/g, '""')}"` : s;
}

function saveText(text, filename) {
  const url = URL.createObjectURL(new Blob([text], { type: 'text/csv' }));
  const a = el('a', { href: url, download: filename, class: 'hidden' });
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

/** Exceedance CSV text (server's column order) for a list of exceedances. */
export function exceedanceCsv(list) {
  const rows = [EXCEEDANCE_CSV_COLUMNS.join(',')];
  for (const e of list) rows.push(EXCEEDANCE_CSV_COLUMNS.map((k) => csvCell(k === 'length_m' ? (e.length_m ?? e.end_m - e.start_m) : e[k])).join(','));
  return `${rows.join('\n')}\n`;
}

/**
 * Profile CSV of a chainage window, in the spec's section-3 columns, from the profile endpoint at full
 * resolution (not downsampled; values as the API rounds them: 3 decimals, speed 2).
 */
export async function profileCsv(fetchRun, fromM, toM, gridM = 0.25) {
  const maxPoints = Math.min(200000, Math.ceil((toM - fromM) / gridM) + 16);
  const params = { from_m: fromM, to_m: toM, channel: 'both', max_points: maxPoints };
  const [pro, ver] = await Promise.all([fetchRun('profile', params), fetchRun('versine', params)]);
  if (pro.downsampled || ver.downsampled) throw new Error('window too long for a browser export; use the whole-run CSV');
  const cols = [pro.distance_m, pro.speed_kmh || [], pro.channels.vertical.value, pro.channels.lateral.value,
    ver.channels.vertical.value, ver.channels.lateral.value];
  const rows = [PROFILE_CSV_COLUMNS.join(',')];
  for (let i = 0; i < pro.distance_m.length; i += 1) rows.push(cols.map((c) => csvCell(c[i], 3)).join(','));
  return `${rows.join('\n')}\n`;
}

/** Export buttons of a section: section-only CSVs (built here) and the whole run's CSVs (server). */
export function sectionExports(runId, sec, exceedances, fetchRun) {
  const stem = `run${runId}_${sec.code}`;
  const profBtn = el('button', { type: 'button', id: 'export-section-profile' }, 'Profile CSV (section)');
  profBtn.addEventListener('click', async () => {
    profBtn.disabled = true;
    try { saveText(await profileCsv(fetchRun, sec.start_m, sec.end_m), `${stem}_profile.csv`); } catch (err) { alert(err.message); } finally { profBtn.disabled = false; }
  });
  const excBtn = el('button', { type: 'button', id: 'export-section-exceedances' }, 'Exceedance CSV (section)');
  excBtn.addEventListener('click', () => saveText(exceedanceCsv(exceedances.map((e) => ({ section: sec.code, ...e }))), `${stem}_exceedances.csv`));
  const base = `/api/v1/runs/${encodeURIComponent(runId)}`;
  return el('div', { class: 'actions', id: 'exports' }, profBtn, excBtn,
    el('a', { class: 'button', id: 'export-profile', href: `${base}/profile.csv`, download: '', title: 'the whole run, from the service' }, 'Profile CSV (run)'),
    el('a', { class: 'button', id: 'export-exceedances', href: `${base}/exceedances.csv`, download: '', title: 'the whole run, from the service' }, 'Exceedances (run)'));
}
