// Runs list: status and progress of every uploaded run, warnings, metadata, the validator's message
// for failed runs. Polls while any run on the page is queued or running.

import { api } from './api.js';
import { el, table, emptyRow, replace } from './dom.js';
import { dateTime, km } from './format.js';
import { startPage } from './layout.js';
import { statusChip } from './levels.js';
import { runProgress } from './widgets.js';

const PAGE = 50;
const POLL_MS = 1500;

function runRow(r) {
  const warnings = r.warnings || [];
  const meta = [r.device, r.train, r.vehicle].filter(Boolean).join(' · ');
  const route = r.line ? `${r.line}${r.direction ? ` (${r.direction})` : ''}` : '–';
  const stations = r.from_station || r.to_station ? `${r.from_station || '?'} → ${r.to_station || '?'}` : '';
  return el('tr', { dataset: { run: String(r.id), status: r.status } },
    el('td', { class: 'num' }, el('a', { href: `/runs/${encodeURIComponent(r.id)}` }, `#${r.id}`)),
    el('td', {}, el('a', { href: `/runs/${encodeURIComponent(r.id)}`, class: 'mono' }, r.filename || '(unnamed)')),
    el('td', {}, statusChip(r.status, r.stage),
      r.status === 'failed' && r.error ? el('div', { class: 'message error detail run-error' }, r.error) : null),
    el('td', { style: { minWidth: '120px' } }, runProgress(r)),
    el('td', {}, route, stations ? el('div', { class: 'muted' }, stations) : null),
    el('td', {}, meta || '–'),
    el('td', {}, dateTime(r.started_at)),
    el('td', {}, dateTime(r.uploaded_at)),
    el('td', { class: 'num' }, km(r.length_km)),
    el('td', {}, warnings.length
      ? el('details', {}, el('summary', {}, `${warnings.length} warning${warnings.length > 1 ? 's' : ''}`),
        el('ul', { class: 'warnings' }, warnings.map((w) => el('li', {}, w))))
      : el('span', { class: 'muted' }, 'none')));
}

startPage('runs', async (user, main) => {
  const q = new URLSearchParams(location.search);
  const state = { line: q.get('line') || '', status: q.get('status') || '', offset: Number(q.get('offset') || 0) };
  let lines = [];
  try { lines = await api('/api/v1/lines'); } catch { lines = []; }

  const lineSel = el('select', { id: 'filter-line' }, el('option', { value: '' }, 'all lines'),
    (Array.isArray(lines) ? lines : []).map((l) => el('option', { value: l.code, selected: l.code === state.line }, l.code)));
  const statusSel = el('select', { id: 'filter-status' }, ['', 'queued', 'running', 'done', 'failed'].map((s) =>
    el('option', { value: s, selected: s === state.status }, s || 'any status')));
  const counter = el('span', { class: 'muted', id: 'runs-total' });
  const pager = el('div', { class: 'actions' });
  const t = table([{ label: 'Id', num: true }, { label: 'File' }, { label: 'Status' }, { label: 'Progress' },
    { label: 'Line / stations' }, { label: 'Device · train · vehicle' }, { label: 'Recorded' }, { label: 'Uploaded' },
    { label: 'Length', num: true }, { label: 'Warnings' }], 'runs-table');

  main.replaceChildren(
    el('div', { class: 'page-head' }, el('h1', {}, 'Runs'), counter,
      el('div', { class: 'actions' },
        el('div', {}, el('label', { for: 'filter-line' }, 'Line'), lineSel),
        el('div', {}, el('label', { for: 'filter-status' }, 'Status'), statusSel))),
    el('div', { class: 'panel' }, t.wrap, pager));

  let timer = null;
  async function refresh() {
    clearTimeout(timer);
    const res = await api('/api/v1/runs', { params: { line: state.line, status: state.status, limit: PAGE, offset: state.offset } });
    const items = (res && res.items) || [];
    replace(t.tbody, items.length ? items.map(runRow) : emptyRow(10, 'No runs.'));
    const total = res.total ?? items.length;
    counter.textContent = `${total} run${total === 1 ? '' : 's'}`;
    const prev = el('button', { type: 'button', disabled: state.offset <= 0 }, '‹ newer');
    const next = el('button', { type: 'button', disabled: state.offset + PAGE >= (res.total ?? 0) }, 'older ›');
    prev.addEventListener('click', () => { state.offset = Math.max(0, state.offset - PAGE); update(); });
    next.addEventListener('click', () => { state.offset += PAGE; update(); });
    replace(pager, prev, el('span', { class: 'muted' }, `${items.length ? state.offset + 1 : 0}–${state.offset + items.length}`), next);
    if (items.some((r) => r.status === 'queued' || r.status === 'running')) timer = setTimeout(() => refresh().catch(() => {}), POLL_MS);
  }
  function update() {
    const p = new URLSearchParams();
    if (state.line) p.set('line', state.line);
    if (state.status) p.set('status', state.status);
    if (state.offset) p.set('offset', String(state.offset));
    history.replaceState(null, '', `/runs${p.toString() ? `?${p}` : ''}`);
    refresh();
  }
  lineSel.addEventListener('change', () => { state.line = lineSel.value; state.offset = 0; update(); });
  statusSel.addEventListener('change', () => { state.status = statusSel.value; state.offset = 0; update(); });
  await refresh();
});
