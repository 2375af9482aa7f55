// Run detail: metadata, analysis progress (polled until done), the validator's or analyser's message
// for a failed run, warnings, per-section results, and the same charts as the section view over the
// whole run.

import { api, hasRole } from './api.js';
import { calibrationPanel } from './calibration.js';
import { el, replace, errorBox } from './dom.js';
import { dateTime, km, num, stationNamer } from './format.js';
import { parseTolerances, statusChip } from './levels.js';
import { startPage } from './layout.js';
import { ChainageViewer, renderPsd } from './plots.js';
import { exceedanceTable, exportLinks, facts, runProgress, runSectionsTable, toleranceNote } from './widgets.js';

const POLL_MS = 1000;

function runId() {
  const m = location.pathname.match(/^\/runs\/([^/]+)\/?$/);
  if (!m) throw new Error(`not a run address: ${location.pathname}`);
  return decodeURIComponent(m[1]);
}

function metaFacts(run) {
  const a = run.analysis || {};
  const timings = a.timings_s ? Object.values(a.timings_s).reduce((s, v) => s + (Number(v) || 0), 0) : null;
  return facts([
    ['Line', run.line ? `${run.line}${run.direction ? ` (${run.direction})` : ''}` : 'not placed on a line'],
    ['Stations', run.from_station || run.to_station ? `${run.from_station || '?'} → ${run.to_station || '?'}` : null],
    ['Vehicle', run.vehicle], ['Device', run.device], ['Train', run.train],
    ['Recorded', dateTime(run.started_at)], ['Uploaded', dateTime(run.uploaded_at)],
    ['Length', km(run.length_km)],
    ['Algorithm', a.algorithm_version], ['Analysis time', timings !== null ? `${num(timings, 1)} s` : null],
    ['SHA-256', run.sha256 ? el('span', { class: 'mono', title: run.sha256 }, `${run.sha256.slice(0, 12)}…`) : null],
  ], 'run-facts');
}

function summaryFacts(summary) {
  if (!summary || typeof summary !== 'object') return null;
  const pairs = [];
  for (const [k, v] of Object.entries(summary)) {
    if (v === null || typeof v === 'object') continue;
    pairs.push([k.replace(/_/g, ' '), typeof v === 'number' ? num(v, 3) : String(v)]);
  }
  return pairs.length ? facts(pairs, 'run-summary') : null;
}

startPage('runs', async (user, main) => {
  const id = runId();
  let run = await api(`/api/v1/runs/${encodeURIComponent(id)}`);
  document.title = `Run #${id} · TrackScope`;
  const head = el('div', { class: 'page-head' });
  const progressBox = el('div', { id: 'run-progress-box' });
  const body = el('div', { id: 'run-body' });
  main.replaceChildren(head, progressBox, body);

  function drawHead() {
    const reanalyze = hasRole(user, 'engineer') && (run.status === 'done' || run.status === 'failed')
      ? el('button', { type: 'button', id: 'reanalyze' }, 'Re-analyse') : null;
    if (reanalyze) {
      reanalyze.addEventListener('click', async () => {
        reanalyze.disabled = true;
        try {
          await api(`/api/v1/runs/${encodeURIComponent(id)}/reanalyze`, { method: 'POST' });
          run = await api(`/api/v1/runs/${encodeURIComponent(id)}`);
          drawHead();
          poll();
        } catch (err) {
          progressBox.appendChild(errorBox('Re-analysis was refused.', err.message));
          reanalyze.disabled = false;
        }
      });
    }
    replace(head,
      el('div', {},
        el('div', { class: 'muted' }, el('a', { href: '/runs' }, 'Runs'), ' / ', `#${run.id}`),
        el('h1', {}, `Run #${run.id} `, statusChip(run.status, run.stage)),
        el('div', { class: 'mono', id: 'run-filename' }, run.filename || '')),
      el('div', { class: 'actions' }, run.status === 'done' ? exportLinks(run.id) : null, reanalyze));
    const warnings = run.warnings || [];
    replace(progressBox,
      el('section', { class: 'panel' }, metaFacts(run)),
      run.status === 'queued' || run.status === 'running'
        ? el('section', { class: 'panel', id: 'progress-panel' }, el('h2', {}, 'Analysis in progress'), runProgress(run)) : null,
      run.status === 'failed' ? errorBox('The analysis failed.', run.error || 'no message') : null,
      warnings.length ? el('section', { class: 'panel', id: 'warnings' }, el('h2', {}, `Warnings (${warnings.length})`),
        el('ul', {}, warnings.map((w) => el('li', {}, w)))) : null);
  }

  async function poll() {
    drawHead();
    while (run.status === 'queued' || run.status === 'running') {
      await new Promise((r) => setTimeout(r, POLL_MS));
      run = await api(`/api/v1/runs/${encodeURIComponent(id)}`);
      drawHead();
    }
    if (run.status === 'done') await drawResults();
  }

  async function drawResults() {
    const [sections, exceedances, psd] = await Promise.all([
      api(`/api/v1/runs/${encodeURIComponent(id)}/sections`),
      api(`/api/v1/runs/${encodeURIComponent(id)}/exceedances`),
      api(`/api/v1/runs/${encodeURIComponent(id)}/psd`),
    ]);
    let tol = parseTolerances(null);
    let stationName = stationNamer(null);
    let hasReference = false;
    if (run.line) {
      try {
        const refs = await api('/api/v1/references');
        hasReference = (Array.isArray(refs) ? refs : []).some((r) => r.line === run.line && r.is_current !== false);
      } catch { /* overlay is optional */ }
      try {
        const line = await api(`/api/v1/lines/${encodeURIComponent(run.line)}`);
        tol = parseTolerances(line.tolerances);
        stationName = stationNamer(line.stations);
      } catch { /* the line was removed */ }
    }
    const flatTol = tol.flat;
    const order = tol.order;
    const versineEl = el('div', { class: 'plot plot-versine', id: 'versine-plot' });
    const profileEl = el('div', { class: 'plot plot-profile', id: 'profile-plot' });
    const psdEl = el('div', { class: 'plot plot-psd', id: 'psd-plot' });
    const status = el('div', { class: 'plot-note', id: 'window-status' });
    const summary = summaryFacts(run.summary);
    replace(body,
      summary ? el('section', { class: 'panel' }, el('h2', {}, 'Run summary'), summary) : null,
      el('section', { class: 'panel' }, el('h2', {}, 'Sections'), runSectionsTable(sections || [], run.line, order, stationName)),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, '10 m chord versine (whole run)'),
        el('span', { class: 'plot-note' }, 'drag to zoom along chainage, double-click to reset; ◆ exceedance peaks'),
        toleranceNote(tol)), versineEl, status),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Exceedances'),
        el('span', { class: 'muted' }, `${(exceedances || []).length} in this run`)),
      exceedanceTable(exceedances || [], order, (e) => {
        const w = 60;
        viewer.zoomTo(Math.max(viewer.extent[0], e.peak_m - w), Math.min(viewer.extent[1], e.peak_m + w))
          .then(() => versineEl.scrollIntoView({ behavior: 'smooth', block: 'center' }));
      }, { showSection: true })),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Estimated profile and speed')), profileEl),
      el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Power spectral density (whole run)')), psdEl),
      calibrationPanel(id, user));
    const viewer = new ChainageViewer({
      versineEl, profileEl, statusEl: status, extent: null, tolerances: flatTol, order, exceedances: exceedances || [],
      fetchRun: (kind, params) => api(`/api/v1/runs/${encodeURIComponent(id)}/profile`, { params: { ...params, kind } }),
      fetchRef: hasReference
        ? (kind, params) => api(`/api/v1/lines/${encodeURIComponent(run.line)}/reference/profile`, { params: { ...params, kind } })
        : null,
    });
    await viewer.load();
    await renderPsd(psdEl, psd);
    const m = location.hash.match(/at=(-?[\d.]+)/);
    if (m) {
      const at = Number(m[1]);
      await viewer.zoomTo(Math.max(viewer.extent[0], at - 60), Math.min(viewer.extent[1], at + 60));
    }
  }

  await poll();
});
