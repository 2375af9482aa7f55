// Run detail: metadata, analysis progress (polled with backoff until done), the analyser's message
// for a failed run, warnings, the analysis summary, per-section results, and the same charts as the
// section view over the whole run.

import { api, hasRole } from './api.js';
import { calibrationPanel } from './calibration.js';
import { el, replace } from './dom.js';
import { chartFigure, loadPlotly } from './charts.js';
import { km, length, stationNamer } from './format.js';
import { parseTolerances, statusChip } from './levels.js';
import { startPage } from './layout.js';
import { Notices, errorBox, requestErrorBox, warnBox } from './notices.js';
import { ChainageViewer, renderPsd } from './plots.js';
import { Poller } from './poll.js';
import { recordedEl, timeEl } from './times.js';
import { measureChannelsPanel, reportLinks } from './reports.js';
import {
  checkState, exceedanceCount, exceedanceTable, exportLinks, facts, runProgress, runSectionsTable, runSummaryPanel,
  stageList, toleranceNote,
} from './widgets.js';
import { runConditionBlock } from './condition.js';

const POLL_MS = 1000;

function runId() {
  const m = location.pathname.match(/^\/runs\/([^/]+)\/?$/);
  if (!m) throw new Error(`not a run address: ${location.pathname}`);
  return decodeURIComponent(m[1]);
}

/** "1.50 km from first to last result · 1.43 km analysed" (the same two figures as the summary). */
function lengthText(run) {
  const analysed = run.summary && Number.isFinite(run.summary.length_m) ? run.summary.length_m : null;
  if (!Number.isFinite(run.length_km)) return null;
  return analysed !== null ? `${km(run.length_km)} first to last result · ${length(analysed)} analysed` : km(run.length_km);
}

function metaFacts(run, stationName) {
  return facts([
    ['Line', run.line ? `${run.line}${run.direction ? ` (${run.direction})` : ''}` : 'not on a line'],
    ['Stations', run.from_station || run.to_station ? `${stationName(run.from_station)} → ${stationName(run.to_station)}` : null],
    ['Vehicle', run.vehicle], ['Device', run.device], ['Train', run.train],
    ['Recorded', recordedEl(run)], ['Uploaded', timeEl(run.uploaded_at)],
    ['Length', lengthText(run)],
    ['Size', Number.isFinite(run.size_bytes) ? `${(run.size_bytes / 1e6).toFixed(2)} MB` : null],
    ['SHA-256', run.sha256 ? el('span', { class: 'mono', title: run.sha256 }, `${run.sha256.slice(0, 12)}…`) : null],
  ], 'run-facts');
}

/** What to do about a failed analysis. */
function failureAdvice(run) {
  const msg = String(run.error || '');
  if (/vehicle/i.test(msg)) return 'The metadata names a vehicle the service does not know. An engineer can store it (POST /api/v1/vehicles) under that name and press Re-analyse.';
  if (/GNSS|speed/i.test(msg)) return 'The analysis needs GNSS speed or positions for the distance travelled. Record with GNSS (location) switched on and upload the new file; re-analysing this one will fail again.';
  if (/line|station/i.test(msg)) return 'The line or a station named in the run\'s metadata is not (or no longer) defined. Correct the run\'s metadata (PATCH /api/v1/runs/{id}) or restore the line\'s stations (Lines page), then press Re-analyse.';
  return 'If the message names something missing on the service (vehicle, line, reference), add it and press Re-analyse. If the recording itself is at fault, fix it and upload it as a new file.';
}

startPage('runs', async (user, main) => {
  const id = runId();
  let run = await api(`/api/v1/runs/${encodeURIComponent(id)}`);
  document.title = `Run #${id} · TrackScope`;
  const head = el('div', { class: 'page-head' });
  const notices = new Notices();
  const progressBox = el('div', { id: 'run-progress-box' });
  const body = el('div', { id: 'run-body' });
  main.replaceChildren(head, notices.node, progressBox, body);
  const firstSeen = Date.now();

  let line = null;
  const lineLoad = run.line
    ? api(`/api/v1/lines/${encodeURIComponent(run.line)}`).catch((err) => {
      notices.show('line', warnBox(`Line ${run.line} could not be loaded.`, err.message,
        'Station names, tolerance bands and the reference overlay are missing below; reload to try again.'));
      return null;
    })
    : Promise.resolve(null);
  line = await lineLoad;
  const stationName = stationNamer(line && line.stations);

  const poller = new Poller(async () => {
    run = await api(`/api/v1/runs/${encodeURIComponent(id)}`);
    drawHead();
    if (run.status === 'queued' || run.status === 'running') return true;
    if (run.status === 'done' || (run.status === 'failed' && run.analysis)) {
      drawResults().catch((err) => notices.show('results', requestErrorBox('The results could not be shown.', err)));
    }
    return false;
  }, { intervalMs: POLL_MS, notices, what: `the analysis of run #${id}` });

  function drawHead() {
    const reanalyze = hasRole(user, 'engineer') && (run.status === 'done' || run.status === 'failed')
      ? el('button', { type: 'button', id: 'reanalyze' }, 'Re-analyse') : null;
    if (reanalyze) {
      reanalyze.addEventListener('click', async () => {
        reanalyze.disabled = true;
        try {
          await api(`/api/v1/runs/${encodeURIComponent(id)}/reanalyze`, { method: 'POST' });
          notices.clear('reanalyze');
          drawn = false; // draw the new results when they are stored
          poller.start();
        } catch (err) {
          notices.show('reanalyze', requestErrorBox('Re-analysis was refused.', err));
          reanalyze.disabled = false;
        }
      });
    }
    replace(head,
      el('div', {},
        el('div', { class: 'muted' }, el('a', { href: '/runs' }, 'Runs'), ' / ', `#${run.id}`),
        el('h1', {}, `Run #${run.id} `, statusChip(run.status, run.stage)),
        el('div', { class: 'filename', id: 'run-filename', title: run.filename || '' }, run.filename || '')),
      el('div', { class: 'actions' }, run.status === 'done' ? exportLinks(run.id) : null,
        run.status === 'done' ? reportLinks({ runId: run.id }) : null, reanalyze));
    const warnings = run.warnings || [];
    const running = run.status === 'queued' || run.status === 'running';
    replace(progressBox,
      el('section', { class: 'panel' }, metaFacts(run, stationName)),
      running
        ? el('section', { class: 'panel', id: 'progress-panel' }, el('h2', {}, 'Analysis in progress'), runProgress(run),
          stageList(run, { queuedForS: (Date.now() - firstSeen) / 1000 }),
          run.analysis ? el('p', { class: 'plot-note' }, 'The previous results stay shown below until the new ones are stored.') : null)
        : null,
      run.status === 'failed'
        ? errorBox('The analysis failed.', run.error || 'The analyser gave no message.', failureAdvice(run)) : null,
      run.status === 'failed' && run.analysis
        ? el('p', { class: 'message info', id: 'previous-results', role: 'status' },
          'The results below are from the previous analysis (', timeEl(run.analysis.finished_at), '); they stay until an analysis succeeds.')
        : null,
      warnings.length ? el('section', { class: 'panel', id: 'warnings' }, el('h2', {}, `Warnings of the analysis (${warnings.length})`),
        el('ul', {}, warnings.map((w) => el('li', {}, w)))) : null);
  }

  let drawn = false;
  async function drawResults() {
    if (drawn) return;
    drawn = true;
    const plotly = loadPlotly();
    plotly.catch(() => {});
    const rid = encodeURIComponent(id);
    const [sections, exceedances, psd] = await Promise.all([
      api(`/api/v1/runs/${rid}/sections`), api(`/api/v1/runs/${rid}/exceedances`), api(`/api/v1/runs/${rid}/psd`),
    ]);
    let hasReference = false;
    if (run.line) {
      try {
        const refs = await api('/api/v1/references');
        hasReference = (Array.isArray(refs) ? refs : []).some((r) => r.line === run.line && r.is_current !== false);
      } catch (err) {
        notices.show('refs', warnBox('Whether the line has a recording-car reference could not be checked.', err.message,
          'The charts are shown without the reference overlay; reload to try again.'));
      }
    }
    const tol = parseTolerances(line && line.tolerances);
    const state = checkState(run, line ? tol : parseTolerances(null), (exceedances || []).length);
    const placed = !!(run.analysis && run.analysis.referenced);
    const axisTitle = placed ? 'chainage (km+m)' : 'distance travelled (km+m)';
    const versine = chartFigure({ id: 'versine-plot', cls: 'plot plot-versine', label: '10 m chord versine of the whole run' });
    const profile = chartFigure({ id: 'profile-plot', cls: 'plot plot-profile', label: 'estimated profile and speed' });
    const psdFig = chartFigure({ id: 'psd-plot', cls: 'plot plot-psd', label: 'power spectral density of the whole run' });
    const status = el('div', { class: 'plot-note', id: 'window-status' });
    const sectionsEmpty = !run.line ? 'Not on a line: the results are along the distance travelled, without sections.'
      : !placed ? `The run could not be placed on line ${run.line} (see the warnings): no sections.` : 'The run covers no section of its line.';
    const exc = exceedances || [];
    const channels = measureChannelsPanel(id, null);
    replace(body,
      el('section', { class: 'panel', id: 'summary-panel' }, el('h2', {}, 'Analysis summary'), runSummaryPanel(run, stationName)),
      run.line ? runConditionBlock(id) : null, // its part in the line's fused condition (issue 9)
      el('section', { class: 'panel', id: 'sections-panel' }, el('h2', {}, 'Sections'), (sections || []).length
        ? runSectionsTable(sections, run.line, tol.order, stationName, sectionsEmpty)
        : el('p', { class: 'muted', id: 'no-sections' }, sectionsEmpty)),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, '10 m chord versine (whole run)'),
        el('span', { class: 'plot-note' }, `mm, vertical above lateral, along the ${axisTitle.replace(/ \(km\+m\)$/, '')}; drag to zoom, double-click to reset${state.checked ? '; ◆ exceedance peaks' : ''}`),
        toleranceNote(tol, state)), versine.figure, status),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Exceedances'),
        exceedanceCount(exc.length, 'run', state)),
      exceedanceTable(exc, tol.order, (e) => {
        const w = 60;
        viewer.zoomTo(Math.max(viewer.extent[0], e.peak_m - w), Math.min(viewer.extent[1], e.peak_m + w))
          .then(() => versine.plot.scrollIntoView({ behavior: 'smooth', block: 'center' }));
      }, { showSection: true, ...state })),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Estimated profile and speed'),
        el('span', { class: 'plot-note' }, 'profiles in mm, band-limited 6–60 m wavelength; speed in km/h; zoom is linked with the versine chart')), profile.figure),
      channels.panel,
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Power spectral density (whole run)'),
        el('span', { class: 'plot-note' }, 'grey: FRA class curves 1–6, the assigned class solid')), psdFig.figure),
      calibrationPanel(id, user));
    const viewer = new ChainageViewer({
      versineEl: versine.plot, profileEl: profile.plot, statusEl: status, extent: null, tolerances: tol.flat, order: tol.order,
      exceedances: exc, axisTitle,
      fetchRun: (kind, params) => api(`/api/v1/runs/${rid}/profile`, { params: { ...params, kind } }),
      fetchRef: hasReference && placed
        ? (kind, params) => api(`/api/v1/lines/${encodeURIComponent(run.line)}/reference/profile`, { params: { ...params, kind } })
        : null,
      onRefError: (err) => notices.show('ref', warnBox('The recording-car reference could not be loaded for the charts.', err.message, 'The run is shown without it.')),
    });
    await viewer.load();
    performance.mark('trackscope:run-first-render'); // tests/browser/bench_first_render.py reads these marks
    await Promise.all([renderPsd(psdFig.plot, psd), channels.draw()]);
    performance.mark('trackscope:run-complete');
    const m = location.hash.match(/at=(-?[\d.]+)/);
    if (m) {
      const at = Number(m[1]);
      await viewer.zoomTo(Math.max(viewer.extent[0], at - 60), Math.min(viewer.extent[1], at + 60));
    }
  }

  drawHead();
  if (run.status === 'queued' || run.status === 'running') poller.start();
  else if (run.status === 'done' || (run.status === 'failed' && run.analysis)) await drawResults();
});
