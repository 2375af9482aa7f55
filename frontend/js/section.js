// Section view: versine and profile charts along chainage (linked zoom, refetch on zoom),
// recording-car reference overlay with its scores, tolerance bands, exceedances (table linked to
// the charts), PSD against the FRA classes, speed, and the section's history across runs.

import { api } from './api.js';
import { el, byId, replace } from './dom.js';
import { chartFigure, loadPlotly } from './charts.js';
import { chainage, length, stationNamer } from './format.js';
import { parseTolerances } from './levels.js';
import { startPage } from './layout.js';
import { Notices, errorBox, infoBox, requestErrorBox, warnBox } from './notices.js';
import { ChainageViewer, renderPsd, renderHistory } from './plots.js';
import { itemTimeText, recordedEl, timeEl } from './times.js';
import { measureChannelsPanel, reportLinks } from './reports.js';
import {
  checkState, exceedanceCount, exceedanceTable, scoresTable, sectionFacts, sectionExports, toleranceNote,
} from './widgets.js';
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

/** What the PSD panel's note says about the curves, the band and the estimator. */
function psdNote(psd) {
  const d = psd && (psd.vertical || psd.lateral);
  if (!d) return 'no PSD for this section';
  const conv = d.fra_convention || d.convention || '';
  const band = Array.isArray(d.band_m) ? ` · band ${d.band_m[0]}–${d.band_m[1]} m` : '';
  return `grey: FRA class curves 1–6 (${conv || 'convention not stated'}), the assigned class solid${band}${d.note ? `; ${d.note}` : ''}`;
}

/** The reference panel: which recording it is and the scores of the run shown. */
function referencePanel(reference, refInfo, scores) {
  const about = refInfo
    ? el('p', { class: 'plot-note', id: 'reference-about' }, 'Recording ', el('span', { class: 'filename', title: refInfo.filename }, refInfo.filename || `#${refInfo.id}`),
      refInfo.recorded_at ? [', recorded ', timeEl(refInfo.recorded_at, { kind: 'recorded' })] : null,
      ', uploaded ', timeEl(refInfo.uploaded_at),
      Number.isFinite(refInfo.start_m) ? ` · covers ${chainage(refInfo.start_m)} – ${chainage(refInfo.end_m)}` : '')
    : null;
  let body;
  if (scores) body = scoresTable(scores);
  else if (reference.available) body = el('p', { class: 'muted', id: 'no-reference' }, 'This run was analysed without the current reference: no scores. Re-analyse the run (run page) to score it.');
  else body = el('p', { class: 'muted', id: 'no-reference' }, 'No recording-car reference for this line: nothing to compare with. An engineer can upload one (POST /api/v1/lines/{code}/references).');
  return el('section', { class: 'panel', id: 'reference-panel' },
    el('div', { class: 'panel-head' }, el('h2', {}, 'Reference (track recording car)')),
    about, body,
    scores ? el('p', { class: 'plot-note' }, 'RMSD: RMS difference in % of the reference RMS; CC: correlation coefficient; RMSE in mm; samples at 0.25 m (dissertation ch. 5).') : null);
}

startPage('lines', async (user, main) => {
  const plotly = loadPlotly(); // in parallel with the data
  plotly.catch(() => {});
  const { lineCode, sectionCode } = parsePath();
  const base = `/api/v1/lines/${encodeURIComponent(lineCode)}`;
  // Everything the first screen needs is asked for at once (the reference list too, used when the line has one).
  const refsP = api('/api/v1/references').then((r) => ({ refs: r }), (err) => ({ err }));
  const [data, line] = await Promise.all([api(`${base}/sections/${encodeURIComponent(sectionCode)}`), api(base)]);
  const sec = data.section;
  const tol = parseTolerances(line && line.tolerances);
  const order = tol.order;
  const tableState = checkState({ line: lineCode }, tol);
  const history = data.history || [];
  const stationName = stationNamer(line && line.stations);
  const title = `${stationName(sec.from_station)} → ${stationName(sec.to_station)}`;
  document.title = `${title} · ${lineCode} · TrackScope`;
  const notices = new Notices();

  const runSel = el('select', { id: 'run-select' });
  const sortedHistory = [...history].sort((a, b) => Date.parse(b.run_started_at) - Date.parse(a.run_started_at));
  const latestRunId = data.latest ? (data.latest.run_id ?? (sortedHistory[0] && sortedHistory[0].run_id)) : null;
  for (const h of sortedHistory) {
    runSel.appendChild(el('option', { value: String(h.run_id), selected: String(h.run_id) === String(latestRunId) },
      `run #${h.run_id} · ${itemTimeText(h)}${h.worst_level ? ` · ${h.worst_level}` : ''}`));
  }

  main.replaceChildren(
    el('div', { class: 'page-head' },
      el('div', {},
        el('div', { class: 'muted' }, el('a', { href: '/' }, 'Lines'), ' / ', `${lineCode}${line && line.name ? ` · ${line.name}` : ''}`),
        el('h1', { id: 'section-title' }, title),
        el('div', { class: 'muted', id: 'section-range' }, `Section ${sec.code} · ${chainage(sec.start_m)} – ${chainage(sec.end_m)} · ${length(sec.end_m - sec.start_m)}`)),
      el('div', { class: 'actions' }, sortedHistory.length ? el('div', {}, el('label', { for: 'run-select' }, 'Run shown (recorded)'), runSel) : null)),
    notices.node,
    el('div', { id: 'section-condition' }), // the fused condition first (issue 9); the single run below
    el('div', { id: 'section-body' }));
  mountSectionCondition(byId('section-condition'), lineCode, sec, user).catch((err) => byId('section-condition').appendChild(errorBox('The fused condition could not be shown.', err.message)));

  if (!data.latest) {
    byId('section-body').appendChild(infoBox('No analysed run covers this section yet.', null,
      `Upload a run on line ${lineCode} that passes ${stationName(sec.from_station)} – ${stationName(sec.to_station)}; its results appear here when the analysis is done.`));
    return;
  }

  const reference = data.reference || { available: false };
  const body = byId('section-body');
  let refInfo = null;
  if (reference.available) {
    const { refs, err } = await refsP;
    if (err) notices.show('ref-info', warnBox('The reference recording\'s details could not be loaded.', err.message, 'The overlay and scores are still shown; reload to try again.'));
    else refInfo = (Array.isArray(refs) ? refs : []).find((r) => r.line === lineCode && r.is_current !== false) || null;
  }

  /** The "run #N · recorded ... · vehicle · direction" line of the condition panel. */
  function runShown(runId, run) {
    return el('span', { class: 'muted', id: 'run-shown' }, 'run ', el('a', { href: `/runs/${encodeURIComponent(runId)}` }, `#${runId}`),
      !run ? '' : run.started_at ? [' · recorded ', recordedEl(run)] : [' · uploaded ', timeEl(run.uploaded_at)],
      run && run.vehicle ? ` · ${run.vehicle}` : '', run && run.direction ? ` · ${run.direction}` : '');
  }

  async function showRun(runId) {
    // The run's own facts are not needed for the charts: they arrive while the charts load.
    const runP = api(`/api/v1/runs/${encodeURIComponent(runId)}`);
    runP.catch(() => {});
    let result;
    if (String(runId) === String(latestRunId) && data.latest) result = data.latest;
    else {
      const list = await api(`/api/v1/runs/${encodeURIComponent(runId)}/sections`);
      result = (list || []).find((s) => s.code === sec.code);
      if (!result) throw new Error(`run ${runId} has no result for section ${sec.code}`);
    }
    const exceedances = result.exceedances || [];
    const state = checkState({ line: lineCode }, tol, exceedances.length);
    const fetchRun = (kind, params) => api(`/api/v1/runs/${encodeURIComponent(runId)}/profile`, { params: { ...params, kind } });
    const extent = [sec.start_m, sec.end_m];

    const versine = chartFigure({ id: 'versine-plot', cls: 'plot plot-versine', label: '10 m chord versine of this section' });
    const profile = chartFigure({ id: 'profile-plot', cls: 'plot plot-profile', label: 'estimated profile and speed' });
    const psd = chartFigure({ id: 'psd-plot', cls: 'plot plot-psd', label: 'power spectral density' });
    const hist = chartFigure({ id: 'history-plot', cls: 'plot plot-history', label: 'history of this section' });
    const status = el('div', { class: 'plot-note', id: 'window-status' });
    // Scores belong to the run shown (the API's reference.scores are the newest run's).
    const scores = result.scores || null;
    const channels = measureChannelsPanel(runId, extent);

    replace(body,
      el('section', { class: 'panel' },
        el('div', { class: 'panel-head' }, el('h2', {}, 'Condition'), runShown(runId, null), sectionExports(runId, sec), reportLinks({ runId })),
        sectionFacts(result, order, state)),
      el('section', { class: 'panel' },
        el('div', { class: 'panel-head' }, el('h2', {}, '10 m chord versine'),
          el('span', { class: 'plot-note' }, 'mm, vertical above lateral; drag to zoom along chainage, double-click to reset; tolerance bands shaded; ◆ exceedance peaks'),
          toleranceNote(tol, state)),
        versine.figure, status),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Exceedances'),
        exceedanceCount(exceedances.length, 'section', state)),
      exceedanceTable(exceedances, order, (e) => zoomAround(viewer, e.peak_m, extent).then(() => versine.plot.scrollIntoView({ behavior: 'smooth', block: 'center' })), state)),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Estimated profile and speed'),
        el('span', { class: 'plot-note' }, 'profiles in mm, band-limited 6–60 m wavelength; speed in km/h; zoom is linked with the versine chart')), profile.figure),
      channels.panel,
      el('div', { class: 'grid-history' },
        el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'History of this section'),
          el('span', { class: 'plot-note' }, 'per run: largest 200 m SD and largest |10 m versine| (mm), worst level as a square; click a point to show that run')), hist.figure),
        referencePanel(reference, refInfo, scores)),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Power spectral density'),
        el('span', { class: 'plot-note', id: 'psd-note' }, psdNote(result.psd))), psd.figure));

    const viewer = new ChainageViewer({
      versineEl: versine.plot, profileEl: profile.plot, statusEl: status, extent, tolerances: tol.flat, order, exceedances, fetchRun,
      fetchRef: reference.available ? (kind, params) => api(`${base}/reference/profile`, { params: { ...params, kind } }) : null,
      onRefError: (err) => notices.show('ref', warnBox('The recording-car reference could not be loaded for the charts.', err.message, 'The run is shown without it; zoom or reload to try again.')),
    });
    runP.then((run) => byId('run-shown').replaceWith(runShown(runId, run)),
      (err) => notices.show('run-facts', warnBox(`The facts of run #${runId} could not be loaded.`, err.message, 'The charts are shown; reload for the recording time and vehicle.')));
    await viewer.load();
    await runP.catch(() => null);
    performance.mark('trackscope:section-first-render'); // read by tests/browser/bench_first_render.py
    await Promise.all([
      channels.draw(),
      renderPsd(psd.plot, result.psd),
      renderHistory(hist.plot, history, order, (id) => { runSel.value = String(id); runSel.dispatchEvent(new Event('change')); }),
    ]);
    performance.mark('trackscope:section-complete');
    const at = hashAt();
    if (at !== null && at >= extent[0] && at <= extent[1]) await zoomAround(viewer, at, extent);
  }

  runSel.addEventListener('change', () => {
    notices.clear('run');
    showRun(runSel.value).catch((err) => notices.show('run', requestErrorBox(`Could not show run #${runSel.value}.`, err)));
  });
  await showRun(latestRunId);
});
