// Runs list: status and progress of every uploaded run, warnings, metadata, the analyser's message
// for failed runs. Polls (with backoff on errors) while any run on the page is queued or running.

import { api } from './api.js';
import { el, table, emptyRow, replace } from './dom.js';
import { km } from './format.js';
import { startPage } from './layout.js';
import { statusChip } from './levels.js';
import { Notices, requestErrorBox, warnBox } from './notices.js';
import { Poller } from './poll.js';
import { recordedEl, timeEl } from './times.js';
import { runProgress } from './widgets.js';

const PAGE = 50;
const POLL_MS = 1500;
const COLUMNS = [{ label: 'Id', num: true }, { label: 'File' }, { label: 'Status' },
  { label: 'Line / stations' }, { label: 'Device / train / vehicle' }, { label: 'Recorded', title: 'in the time zone of the recording' },
  { label: 'Uploaded', title: "in your browser's time zone" }, { label: 'Length', num: true, title: 'first to last result' }];

function runRows(r) {
  const warnings = r.warnings || [];
  const meta = [['device', r.device], ['train', r.train], ['vehicle', r.vehicle]].filter(([, v]) => v);
  const route = r.line ? `${r.line}${r.direction ? ` (${r.direction})` : ''}` : 'not on a line';
  const stations = r.from_station || r.to_station ? `${r.from_station || '?'} → ${r.to_station || '?'}` : '';
  const running = r.status === 'queued' || r.status === 'running';
  const row = el('tr', { dataset: { run: String(r.id), status: r.status } },
    el('td', { class: 'num' }, el('a', { href: `/runs/${encodeURIComponent(r.id)}` }, `#${r.id}`)),
    el('td', {}, el('a', { href: `/runs/${encodeURIComponent(r.id)}`, class: 'filename', title: r.filename || '' }, r.filename || '(unnamed)')),
    el('td', { class: 'status-cell' }, statusChip(r.status, r.stage), running ? runProgress(r) : null,
      warnings.length ? el('details', { class: 'warnings' }, el('summary', {}, `${warnings.length} warning${warnings.length > 1 ? 's' : ''}`),
        el('ul', {}, warnings.map((w) => el('li', {}, w)))) : null),
    el('td', {}, el('span', { class: r.line ? null : 'muted' }, route), stations ? el('div', { class: 'muted' }, stations) : null),
    el('td', { class: 'meta-cell' }, meta.length ? meta.map(([k, v]) => el('div', { title: `${k}: ${v}` }, v)) : '–'),
    el('td', {}, recordedEl(r, '–')),
    el('td', {}, timeEl(r.uploaded_at)),
    el('td', { class: 'num' }, km(r.length_km)));
  if (r.status !== 'failed') return [row];
  // The analyser's message gets the full width of the table, under its run.
  return [row, el('tr', { class: 'error-row', dataset: { errorOf: String(r.id) } },
    el('td', {}),
    el('td', { colspan: COLUMNS.length - 1 }, el('div', { class: 'message error run-error' },
      el('strong', {}, 'Analysis failed: '), el('span', { class: 'detail-inline' }, r.error || 'the analyser gave no message'),
      ' ', el('a', { href: `/runs/${encodeURIComponent(r.id)}` }, 'what to do')))),
  ];
}

startPage('runs', async (user, main) => {
  const q = new URLSearchParams(location.search);
  const state = { line: q.get('line') || '', status: q.get('status') || '', offset: Number(q.get('offset') || 0) };
  const notices = new Notices();
  let lines = [];
  try {
    lines = await api('/api/v1/lines');
  } catch (err) {
    notices.show('lines', warnBox('The list of lines could not be loaded.', err.message,
      'The line filter offers only the line in the address; reload the page to try again.'));
  }
  const codes = (Array.isArray(lines) ? lines : []).map((l) => l.code);
  if (state.line && !codes.includes(state.line)) codes.push(state.line);
  const lineSel = el('select', { id: 'filter-line' }, el('option', { value: '' }, 'all lines'),
    codes.map((c) => el('option', { value: c, selected: c === state.line }, c)));
  const statusSel = el('select', { id: 'filter-status' }, ['', 'queued', 'running', 'done', 'failed'].map((s) =>
    el('option', { value: s, selected: s === state.status }, s || 'any status')));
  const counter = el('span', { class: 'muted', id: 'runs-total' });
  const pager = el('nav', { class: 'pager', id: 'pager', 'aria-label': 'pages of runs' });
  const t = table(COLUMNS, 'runs-table');

  main.replaceChildren(
    el('div', { class: 'page-head' }, el('h1', {}, 'Runs'), counter,
      el('div', { class: 'actions' },
        el('div', {}, el('label', { for: 'filter-line' }, 'Line'), lineSel),
        el('div', {}, el('label', { for: 'filter-status' }, 'Status'), statusSel))),
    notices.node,
    el('div', { class: 'panel' }, t.wrap, pager));

  const filterText = () => [state.line ? `on line ${state.line}` : '', state.status ? `with status ${state.status}` : ''].filter(Boolean).join(' ');

  async function refresh() {
    const res = await api('/api/v1/runs', { params: { line: state.line, status: state.status, limit: PAGE, offset: state.offset } });
    const items = (res && res.items) || [];
    const total = res.total ?? items.length;
    if (items.length) replace(t.tbody, items.flatMap(runRows));
    else {
      const clear = el('button', { type: 'button', id: 'clear-filters' }, 'Show all runs');
      clear.addEventListener('click', () => { Object.assign(state, { line: '', status: '', offset: 0 }); lineSel.value = ''; statusSel.value = ''; update(); });
      replace(t.tbody, emptyRow(COLUMNS.length, ''));
      const cell = t.tbody.querySelector('td');
      if (state.line || state.status) cell.append(`No runs ${filterText()}. `, clear);
      else cell.append('No runs uploaded yet. Engineers can upload one on the Upload page.');
    }
    counter.textContent = `${total} run${total === 1 ? '' : 's'}${filterText() ? ` ${filterText()}` : ''}`;
    const prev = el('button', { type: 'button', id: 'page-newer', disabled: state.offset <= 0 }, '‹ newer');
    const next = el('button', { type: 'button', id: 'page-older', disabled: state.offset + PAGE >= total }, 'older ›');
    prev.addEventListener('click', () => { state.offset = Math.max(0, state.offset - PAGE); update(); });
    next.addEventListener('click', () => { state.offset += PAGE; update(); });
    replace(pager, prev, el('span', { class: 'pager-text', id: 'pager-text' },
      items.length ? `runs ${state.offset + 1}–${state.offset + items.length} of ${total}` : `none of ${total}`), next);
    return items.some((r) => r.status === 'queued' || r.status === 'running');
  }

  const poller = new Poller(refresh, { intervalMs: POLL_MS, notices, what: 'the list of runs' });
  function update() {
    const p = new URLSearchParams();
    if (state.line) p.set('line', state.line);
    if (state.status) p.set('status', state.status);
    if (state.offset) p.set('offset', String(state.offset));
    history.replaceState(null, '', `/runs${p.toString() ? `?${p}` : ''}`);
    poller.stop();
    refresh().then((more) => { if (more) poller.start(POLL_MS); })
      .catch((err) => notices.show('refresh', requestErrorBox('The runs could not be loaded.', err)));
  }
  lineSel.addEventListener('change', () => { state.line = lineSel.value; state.offset = 0; update(); });
  statusSel.addEventListener('change', () => { state.status = statusSel.value; state.offset = 0; update(); });
  if (await refresh()) poller.start(POLL_MS);
});
