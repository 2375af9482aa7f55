// Upload: a run log (log v1, .csv or .csv.gz) by drag-and-drop or file picker plus its metadata
// (spec section 2). Shows the transfer progress (XMLHttpRequest upload.onprogress), then the analysis
// stages (polling GET /api/v1/runs/{id} with backoff), and the validator's message when the file is
// rejected. An error while following the analysis is not an upload error: the file is stored and the
// analysis goes on; the page says so and keeps trying.

import { api, hasRole, uploadRun } from './api.js';
import { el, replace } from './dom.js';
import { pct } from './format.js';
import { startPage } from './layout.js';
import { Notices, errorBox, infoBox, warnBox } from './notices.js';
import { Poller } from './poll.js';
import { browserOffset, browserZoneName, duration, offsetLabel } from './times.js';
import { progressBar, runStateText, setProgress, stageList } from './widgets.js';

const POLL_MS = 700;

function field(id, label, input, hint) {
  input.id = id;
  const hintEl = hint ? el('div', { class: 'hint', id: `${id}-hint` }, hint) : null;
  if (hintEl) input.setAttribute('aria-describedby', hintEl.id);
  return el('div', { class: 'field' }, el('label', { for: id }, label), input, hintEl);
}

function options(values, selected) {
  return values.map(([v, label]) => el('option', { value: v, selected: v === selected }, label));
}

/** Normalise GET /api/v1/vehicles into [[value, label]]. */
function vehicleOptions(resp) {
  const out = [];
  const add = (item, group) => {
    if (typeof item === 'string') out.push([item, group ? `${item} (${group})` : item]);
    else if (item && typeof item === 'object') {
      const name = item.name ?? item.code ?? item.id ?? item.preset;
      const kind = item.preset === true ? 'preset' : item.preset === false ? 'stored' : group;
      if (name !== undefined) out.push([String(name), `${name}${item.description ? ` – ${item.description}` : ''}${kind ? ` (${kind})` : ''}`]);
    }
  };
  if (Array.isArray(resp)) resp.forEach((i) => add(i));
  else if (resp && typeof resp === 'object') {
    for (const [group, list] of Object.entries(resp)) {
      if (Array.isArray(list)) list.forEach((i) => add(i, group === 'presets' ? '' : group));
      else if (list && typeof list === 'object') Object.keys(list).forEach((k) => add(k, group === 'presets' ? '' : group));
    }
  }
  return out;
}

/** UTC offsets from −12:00 to +14:00 in quarter hours: [[minutes, "UTC+09:00"], ...]. */
function offsetOptions() {
  const out = [];
  for (let m = -12 * 60; m <= 14 * 60; m += 15) out.push([String(m), offsetLabel(m)]);
  return out;
}

/** "2026-12-10T08:15:00" + 540 -> "2026-12-10T08:15:00+09:00". */
export function withOffset(localText, minutes) {
  const t = localText.length === 16 ? `${localText}:00` : localText;
  const a = Math.abs(minutes);
  const p = (n) => String(n).padStart(2, '0');
  return `${t}${minutes < 0 ? '-' : '+'}${p(Math.floor(a / 60))}:${p(a % 60)}`;
}

startPage('upload', async (user, main) => {
  main.replaceChildren(el('div', { class: 'page-head' }, el('h1', {}, 'Upload a run')));
  if (!hasRole(user, 'engineer')) {
    main.appendChild(el('div', { class: 'message info', id: 'upload-forbidden', role: 'status' },
      `Your role (${user.role}) can view results but cannot upload runs. Ask an engineer or an administrator.`));
    return;
  }
  const notices = new Notices();
  main.appendChild(notices.node);
  const [vehicles, lines] = await Promise.all([
    api('/api/v1/vehicles').catch((err) => {
      notices.show('vehicles', warnBox('The vehicle presets could not be loaded.', err.message,
        'You can still upload: the service\'s default vehicle is used, or the one in the file\'s metadata. Reload the page to try again.'));
      return [];
    }),
    api('/api/v1/lines').catch((err) => {
      notices.show('lines', warnBox('The list of lines could not be loaded.', err.message,
        'You can still upload a run without a line; reload the page to choose a line.'));
      return [];
    }),
  ]);
  const lineList = Array.isArray(lines) ? lines : [];

  // ---- file
  const fileInput = el('input', { type: 'file', id: 'file-input', accept: '.csv,.gz,.csv.gz,text/csv,application/gzip', class: 'hidden', 'aria-label': 'log file' });
  const fileName = el('div', { class: 'filename', id: 'file-name' });
  const drop = el('div', { class: 'dropzone', id: 'dropzone', tabindex: 0, role: 'button' },
    el('strong', {}, 'Drop a log file here'), el('div', { class: 'muted' }, 'or click to choose · log v1, .csv or .csv.gz'),
    fileName, fileInput);
  let file = null;
  const setFile = (f) => {
    file = f || null;
    fileName.textContent = file ? `${file.name} · ${(file.size / 1e6).toFixed(2)} MB` : '';
    submit.disabled = !file;
  };
  drop.addEventListener('click', (ev) => { if (ev.target !== fileInput) fileInput.click(); });
  drop.addEventListener('keydown', (ev) => { if (ev.key === 'Enter' || ev.key === ' ') { ev.preventDefault(); fileInput.click(); } });
  fileInput.addEventListener('change', () => setFile(fileInput.files[0]));
  for (const t of ['dragenter', 'dragover']) drop.addEventListener(t, (ev) => { ev.preventDefault(); drop.classList.add('over'); });
  for (const t of ['dragleave', 'drop']) drop.addEventListener(t, (ev) => { ev.preventDefault(); drop.classList.remove('over'); });
  drop.addEventListener('drop', (ev) => { if (ev.dataTransfer.files.length) setFile(ev.dataTransfer.files[0]); });

  // ---- metadata
  const vehicleSel = el('select', {}, el('option', { value: '' }, 'default of the service'), options(vehicleOptions(vehicles)));
  const sensorOn = el('select', {}, options([['car_body', 'car body'], ['front_bogie', 'front bogie']], 'car_body'));
  const sensorX = el('input', { type: 'number', step: '0.1', placeholder: 'preset default' });
  const accConv = el('select', {}, options([['', 'infer from gravity'], ['ios', 'iOS (−specific force)'], ['android', 'Android (+specific force)']], ''));
  const lineSel = el('select', {}, el('option', { value: '' }, 'not on a line'), lineList.map((l) => el('option', { value: l.code }, l.name ? `${l.code} · ${l.name}` : l.code)));
  const dirSel = el('select', {}, options([['', '–'], ['up', 'up (increasing chainage)'], ['down', 'down (decreasing chainage)']], ''));
  const fromSel = el('select', {});
  const toSel = el('select', {});
  const startedAt = el('input', { type: 'datetime-local', step: '1' });
  const zoneName = browserZoneName();
  const zoneSel = el('select', {}, el('option', { value: 'browser' }, `browser: ${offsetLabel(browserOffset())}`), options(offsetOptions(), ''));
  const device = el('input', { type: 'text', placeholder: 'e.g. phone-07' });
  const train = el('input', { type: 'text', placeholder: 'e.g. EMU-1203' });
  const fillStations = () => {
    const line = lineList.find((l) => l.code === lineSel.value);
    const stations = ((line && line.stations) || []).map((st) => (typeof st === 'string' ? { code: st, name: st } : st));
    for (const s of (line && line.sections) || []) {
      for (const c of [s.from_station, s.to_station]) if (!stations.some((st) => st.code === c)) stations.push({ code: c, name: c });
    }
    const label = (st) => (st.name && st.name !== st.code ? `${st.code} · ${st.name}` : st.code);
    for (const sel of [fromSel, toSel]) replace(sel, el('option', { value: '' }, '–'), stations.map((st) => el('option', { value: st.code }, label(st))));
  };
  lineSel.addEventListener('change', fillStations);
  fillStations();

  const submit = el('button', { type: 'submit', class: 'primary', id: 'upload-submit', disabled: true }, 'Upload and analyse');
  const result = el('div', { id: 'upload-result', 'aria-live': 'polite' });
  const transferBar = progressBar({ id: 'transfer-bar', label: 'file transfer' });
  const transferLabel = el('div', { class: 'progress-label', id: 'transfer-label' });
  const transfer = el('div', { id: 'transfer', class: 'hidden' }, el('h3', {}, 'Transfer'), transferBar, transferLabel);
  const analysisBar = progressBar({ id: 'analysis-bar', label: 'analysis' });
  const analysisLabel = el('div', { class: 'progress-label', id: 'analysis-label' });
  const stagesBox = el('div', { id: 'analysis-stages' });
  const analysis = el('div', { id: 'analysis', class: 'hidden' }, el('h3', {}, 'Analysis'), analysisBar, analysisLabel, stagesBox);

  const form = el('form', { id: 'upload-form' },
    drop,
    el('fieldset', {}, el('legend', {}, 'Vehicle and sensor'), el('div', { class: 'form-grid' },
      field('meta-vehicle', 'Vehicle preset', vehicleSel),
      field('meta-sensor-on', 'Sensor on', sensorOn),
      field('meta-sensor-x', 'Sensor position x (m)', sensorX, 'forward of the car-body centre; default: above the front bogie'),
      field('meta-acc-convention', 'Accelerometer convention', accConv))),
    el('fieldset', {}, el('legend', {}, 'Route'), el('div', { class: 'form-grid' },
      field('meta-line', 'Line', lineSel),
      field('meta-direction', 'Direction', dirSel),
      field('meta-from', 'From station', fromSel),
      field('meta-to', 'To station', toSel))),
    el('fieldset', {}, el('legend', {}, 'Recording'), el('div', { class: 'form-grid' },
      field('meta-started', 'Started at (local time of the recording)', startedAt, 'empty: from the log'),
      field('meta-utc-offset', 'Time zone of that time', zoneSel, `sent with the time; pages show the recording in it${zoneName ? ` (this browser: ${zoneName})` : ''}`),
      field('meta-device', 'Device', device),
      field('meta-train', 'Train', train))),
    submit);

  main.appendChild(el('div', { class: 'panel' }, form, transfer, analysis, result));

  function metadata() {
    const m = {};
    if (vehicleSel.value) m.vehicle = vehicleSel.value;
    const sensor = { on: sensorOn.value };
    if (sensorX.value !== '') sensor.x_m = Number(sensorX.value);
    if (accConv.value) sensor.acc_convention = accConv.value;
    m.sensor = sensor;
    if (lineSel.value) m.line = lineSel.value;
    if (dirSel.value) m.direction = dirSel.value;
    if (fromSel.value) m.from_station = fromSel.value;
    if (toSel.value) m.to_station = toSel.value;
    if (startedAt.value) {
      // The recording's own zone goes with the time, so that pages can show it as it was recorded.
      const local = new Date(startedAt.value);
      const minutes = zoneSel.value === 'browser' ? browserOffset(local.getTime()) : Number(zoneSel.value);
      if (!Number.isNaN(local.getTime())) m.started_at = withOffset(startedAt.value, minutes);
    }
    if (device.value.trim()) m.device = device.value.trim();
    if (train.value.trim()) m.train = train.value.trim();
    return m;
  }

  /** Follow the analysis of an uploaded run until it is done or failed. */
  function watch(runId, uploadedAt) {
    analysis.classList.remove('hidden');
    const openLink = (text) => el('a', { href: `/runs/${encodeURIComponent(runId)}`, id: 'open-run' }, text);
    return new Promise((resolve) => {
      const poller = new Poller(async () => {
        const run = await api(`/api/v1/runs/${encodeURIComponent(runId)}`);
        const frac = run.status === 'done' ? 1 : run.progress || 0;
        const text = runStateText(run);
        setProgress(analysisBar, frac, text, run.status);
        analysisLabel.textContent = run.status === 'queued' ? `${text} · ${duration((Date.now() - uploadedAt) / 1000)}` : text;
        replace(stagesBox, stageList(run, { queuedForS: (Date.now() - uploadedAt) / 1000 }));
        if (run.status === 'done') {
          const total = Object.values((run.analysis && run.analysis.timings_s) || {}).reduce((a, v) => a + (Number(v) || 0), 0);
          replace(result, el('div', { class: 'message ok', id: 'upload-done', role: 'status' },
            `Analysis finished${total ? ` in ${duration(total)}` : ''}. `, openLink(`Open run #${runId}`)));
          resolve();
          return false;
        }
        if (run.status === 'failed') {
          const box = errorBox('The file was uploaded, but its analysis failed.', run.error || 'The analyser gave no message.',
            'Open the run for what to do; a re-upload of the same file opens this run again.', [openLink(`Run #${runId}`)]);
          box.id = 'analysis-failed';
          replace(result, box);
          resolve();
          return false;
        }
        return true;
      }, {
        intervalMs: POLL_MS, notices, what: `the analysis of run #${runId} (the file is stored)`,
        onFatal: (err) => {
          replace(result, errorBox(`The file was uploaded as run #${runId}, but its analysis can no longer be followed here.`, err.message,
            'The analysis goes on in the service; open the run to see its state.', [openLink(`Open run #${runId}`)]));
          result.firstChild.id = 'watch-error';
          resolve();
        },
      });
      poller.start();
    });
  }

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    if (!file) return;
    submit.disabled = true;
    replace(result);
    notices.clear('duplicate');
    analysis.classList.add('hidden');
    transfer.classList.remove('hidden');
    const show = (frac, text, state) => { setProgress(transferBar, frac, text, state); transferLabel.textContent = text; };
    show(0, 'starting…');
    let body;
    try {
      ({ body } = await uploadRun(file, metadata(), (loaded, total) =>
        show(loaded / total, `${(loaded / 1e6).toFixed(2)} of ${(total / 1e6).toFixed(2)} MB · ${pct(loaded / total)}`)));
    } catch (err) {
      show(1, err.status === 0 ? 'transfer failed' : `refused by the service (HTTP ${err.status})`, 'failed');
      const [title, advice] = err.status === 422 ? ['The file was rejected; nothing was stored.', 'Correct the file (the message names the line) and upload it again.']
        : err.status === 413 ? ['The file is too large.', 'Compress it (.csv.gz) or split the recording, then upload again.']
          : err.status === 403 ? ['Not allowed.', 'Log in as an engineer to upload runs.']
            : err.status === 0 ? ['Upload failed: the connection broke.', 'Check the network and upload again; nothing was stored.']
              : [`Upload failed (HTTP ${err.status}).`, 'Try again; if it fails again, ask the administrator to look at the service log.'];
      replace(result, errorBox(title, err.message, advice));
      result.firstChild.id = 'upload-error';
      submit.disabled = !file;
      return;
    }
    show(1, 'transferred', 'done');
    if (body.duplicate) {
      notices.show('duplicate', infoBox('This file was uploaded before: showing the existing run.', null, null,
        [el('a', { href: `/runs/${encodeURIComponent(body.id)}`, id: 'upload-duplicate' }, `Run #${body.id}`)]));
    }
    await watch(body.id, Date.now());
    submit.disabled = !file;
  });
});
