// Section view: versine and profile charts along chainage (linked zoom, refetch on zoom),
// recording-car reference overlay with its scores, tolerance bands, exceedances (table linked to
// the charts), PSD against the FRA classes, speed, and the section's history across runs.

import { api } from './api.js';
import { el, byId, replace, errorBox } from './dom.js';
import { chainage, length, dateTime, stationNamer } from './format.js';
import { parseTolerances } from './levels.js';
import { startPage } from './layout.js';
import { ChainageViewer, renderPsd, renderHistory, REF_COLOR } from './plots.js';
import { exceedanceTable, scoresTable, sectionFacts, sectionExports, toleranceNote } from './widgets.js';
import { mountSectionCondition } from './condition.js';

function parsePath() {
  const m = location.pathname.match(/^\/lines\/([^/]+)\/sections\/([^/]+)\/?$/);
  if (!m) throw new Error(`not a section address: ${location.pathname}`);
  return { lineCode: decodeURIComponent(m[1]), sectionCode: decodeURIComponent(m[2]) };
}

/** Chainage requested in the address (#at=12345.6), or null. */
export function hashAt() {
  const m = location.hash.match(/at=(-?[\d.]+)/);
  return m ? Number(m[1]) : null;
}

function zoomAround(viewer, atM, extent, halfM = 60) {
  const lo = Math.max(extent[0], atM - halfM);
  const hi = Math.min(extent[1], atM + halfM);
  return viewer.zoomTo(lo, hi);
}

startPage('lines', async (user, main) => {
  const { lineCode, sectionCode } = parsePath();
  const base = `/api/v1/lines/${encodeURIComponent(lineCode)}`;
  const [data, line] = await Promise.all([api(`${base}/sections/${encodeURIComponent(sectionCode)}`), api(base)]);
  const sec = data.section;
  const tol = parseTolerances(line && line.tolerances);
  const flatTol = tol.flat;
  const order = tol.order;
  const history = data.history || [];
  const stationName = stationNamer(line && line.stations);
  const title = `${stationName(sec.from_station)} → ${stationName(sec.to_station)}`;
  document.title = `${title} · ${lineCode} · TrackScope`;

  const runSel = el('select', { id: 'run-select' });
  const sortedHistory = [...history].sort((a, b) => String(b.run_started_at).localeCompare(String(a.run_started_at)));
  const latestRunId = data.latest ? (data.latest.run_id ?? (sortedHistory[0] && sortedHistory[0].run_id)) : null;
  for (const h of sortedHistory) {
    runSel.appendChild(el('option', { value: String(h.run_id), selected: String(h.run_id) === String(latestRunId) },
      `run #${h.run_id} · ${dateTime(h.run_started_at)}${h.worst_level ? ` · ${h.worst_level}` : ''}`));
  }

  main.replaceChildren(
    el('div', { class: 'page-head' },
      el('div', {},
        el('div', { class: 'muted' }, el('a', { href: '/' }, 'Lines'), ' / ', `${lineCode}${line && line.name ? ` · ${line.name}` : ''}`),
        el('h1', { id: 'section-title' }, title),
        el('div', { class: 'muted' }, `Section ${sec.code} · ${chainage(sec.start_m)} – ${chainage(sec.end_m)} · ${length(sec.end_m - sec.start_m)}`)),
      el('div', { class: 'actions' }, sortedHistory.length ? el('div', {}, el('label', { for: 'run-select' }, 'Run shown'), runSel) : null)),
    el('div', { id: 'section-condition' }), // the fused condition first (issue 9); the single run below
    el('div', { id: 'section-body' }));
  mountSectionCondition(byId('section-condition'), lineCode, sec, user).catch((err) => byId('section-condition').appendChild(errorBox('The fused condition could not be shown.', err.message)));

  if (!data.latest) {
    byId('section-body').appendChild(el('div', { class: 'message info' }, 'No analysed run covers this section yet.'));
    return;
  }

  const reference = data.reference || { available: false };
  const body = byId('section-body');

  async function showRun(runId) {
    let result;
    if (String(runId) === String(latestRunId) && data.latest) result = data.latest;
    else {
      const list = await api(`/api/v1/runs/${encodeURIComponent(runId)}/sections`);
      result = (list || []).find((s) => s.code === sec.code);
      if (!result) throw new Error(`run ${runId} has no result for section ${sec.code}`);
    }
    const run = await api(`/api/v1/runs/${encodeURIComponent(runId)}`);
    const exceedances = result.exceedances || [];
    const fetchRun = (kind, params) => api(`/api/v1/runs/${encodeURIComponent(runId)}/profile`, { params: { ...params, kind } });
    const extent = [sec.start_m, sec.end_m];

    const versineEl = el('div', { class: 'plot plot-versine', id: 'versine-plot' });
    const profileEl = el('div', { class: 'plot plot-profile', id: 'profile-plot' });
    const psdEl = el('div', { class: 'plot plot-psd', id: 'psd-plot' });
    const histEl = el('div', { class: 'plot plot-history', id: 'history-plot' });
    const status = el('div', { class: 'plot-note', id: 'window-status' });
    // Scores belong to the run shown (the API's reference.scores are the newest run's).
    const scores = result.scores || null;

    replace(body,
      el('section', { class: 'panel' },
        el('div', { class: 'panel-head' }, el('h2', {}, 'Condition'),
          el('span', { class: 'muted' }, 'run ', el('a', { href: `/runs/${encodeURIComponent(runId)}` }, `#${runId}`),
            run.started_at ? ` · recorded ${dateTime(run.started_at)}` : ` · uploaded ${dateTime(run.uploaded_at)}`, run.vehicle ? ` · ${run.vehicle}` : '', run.direction ? ` · ${run.direction}` : ''),
          sectionExports(runId, sec, exceedances, fetchRun)),
        sectionFacts(result, order)),
      el('section', { class: 'panel' },
        el('div', { class: 'panel-head' }, el('h2', {}, '10 m chord versine'),
          el('span', { class: 'plot-note' }, 'drag to zoom along chainage, double-click to reset; tolerance bands shaded; ◆ exceedance peaks'),
          toleranceNote(tol),
          reference.available ? el('span', { class: 'legend-inline' }, el('span', { class: 'swatch', style: { background: REF_COLOR } }), 'recording-car reference') : null),
        versineEl, status),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Exceedances'),
        el('span', { class: 'muted' }, `${exceedances.length} in this section · click a row to show it in the charts`)),
      exceedanceTable(exceedances, order, (e) => zoomAround(viewer, e.peak_m, extent).then(() => versineEl.scrollIntoView({ behavior: 'smooth', block: 'center' })))),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Estimated profile and speed'),
        el('span', { class: 'plot-note' }, 'band-limited 6–60 m; zoom is linked with the versine chart')), profileEl),
      el('div', { class: 'grid-2' },
        el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Reference (track recording car)')),
          scores ? scoresTable(scores)
            : el('p', { class: 'muted', id: 'no-reference' }, reference.available
              ? 'This run was analysed without the current reference; re-analyse it to score it.'
              : 'No recording-car reference for this line.'),
          el('p', { class: 'plot-note' }, 'RMSD in % of the reference RMS, CC = correlation coefficient, RMSE in mm (dissertation ch. 5).')),
        el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'History of this section'),
          el('span', { class: 'plot-note' }, 'per run: largest 200 m SD and worst versine peak; click a point to show that run')), histEl)),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Power spectral density'),
        el('span', { class: 'plot-note', id: 'psd-note' }, psdNote(result.psd))), psdEl));

    const viewer = new ChainageViewer({
      versineEl, profileEl, statusEl: status, extent, tolerances: flatTol, order, exceedances, fetchRun,
      fetchRef: reference.available ? (kind, params) => api(`${base}/reference/profile`, { params: { ...params, kind } }) : null,
    });
    await viewer.load();
    await Promise.all([
      renderPsd(psdEl, result.psd),
      renderHistory(histEl, history, order, (id) => { runSel.value = String(id); runSel.dispatchEvent(new Event('change')); }),
    ]);
    const at = hashAt();
    if (at !== null && at >= extent[0] && at <= extent[1]) await zoomAround(viewer, at, extent);
  }

  function psdNote(psd) {
    const d = psd && (psd.vertical || psd.lateral);
    if (!d) return '';
    const conv = d.fra_convention || d.convention || '';
    const band = Array.isArray(d.band_m) ? ` · band ${d.band_m[0]}–${d.band_m[1]} m` : '';
    return `FRA class curves 1–6 in grey (${conv || 'convention not stated'})${band}; ${d.note || ''}`;
  }

  runSel.addEventListener('change', () => {
    showRun(runSel.value).catch((err) => body.appendChild(errorBox('Could not show this run.', err.message)));
  });
  await showRun(latestRunId);
});
