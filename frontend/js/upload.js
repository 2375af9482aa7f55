// Upload: a run log (log v1, .csv or .csv.gz) by drag-and-drop or file picker plus its metadata
// (spec section 2). Shows the transfer progress (XMLHttpRequest upload.onprogress), then the analysis
// stages (polling GET /api/v1/runs/{id}), and the validator's message when the file is rejected.

import { api, hasRole, uploadRun } from './api.js';
import { el, byId, replace, errorBox } from './dom.js';
import { pct } from './format.js';
import { startPage } from './layout.js';
import { statusChip, statusLabel } from './levels.js';

const POLL_MS = 1000;

function field(id, label, input, hint) {
  input.id = id;
  return el('div', { class: 'field' }, el('label', { for: id }, label), input, hint ? el('div', { class: 'hint' }, hint) : null);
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
      if (name !== undefined) out.push([String(name), `${name}${item.description ? ` – ${item.description}` : ''}${group ? ` (${group})` : ''}`]);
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

startPage('upload', async (user, main) => {
  main.replaceChildren(el('div', { class: 'page-head' }, el('h1', {}, 'Upload a run')));
  if (!hasRole(user, 'engineer')) {
    main.appendChild(el('div', { class: 'message info', id: 'upload-forbidden' },
      `Your role (${user.role}) can view results but cannot upload runs. Ask an engineer or an administrator.`));
    return;
  }
  const [vehicles, lines] = await Promise.all([
    api('/api/v1/vehicles').catch(() => []),
    api('/api/v1/lines').catch(() => []),
  ]);
  const lineList = Array.isArray(lines) ? lines : [];

  // ---- file
  const fileInput = el('input', { type: 'file', id: 'file-input', accept: '.csv,.gz,.csv.gz,text/csv,application/gzip', class: 'hidden' });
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
  const result = el('div', { id: 'upload-result' });
  const transferBar = el('div', { style: { width: '0%' } });
  const transfer = el('div', { id: 'transfer', class: 'hidden' }, el('h3', {}, 'Transfer'),
    el('div', { class: 'progress', id: 'transfer-bar' }, transferBar), el('div', { class: 'progress-label', id: 'transfer-label' }));
  const analysisBar = el('div', { style: { width: '0%' } });
  const analysis = el('div', { id: 'analysis', class: 'hidden' }, el('h3', {}, 'Analysis'),
    el('div', { class: 'progress', id: 'analysis-bar' }, analysisBar), el('div', { class: 'progress-label', id: 'analysis-label' }));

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
      field('meta-started', 'Started at (local time)', startedAt, 'empty: from the log'),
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
      const d = new Date(startedAt.value);
      if (!Number.isNaN(d.getTime())) m.started_at = d.toISOString();
    }
    if (device.value.trim()) m.device = device.value.trim();
    if (train.value.trim()) m.train = train.value.trim();
    return m;
  }

  function setBar(bar, labelId, frac, text, state) {
    bar.style.width = `${Math.round(Math.max(0, Math.min(1, frac)) * 100)}%`;
    bar.parentElement.className = `progress ${state || ''}`;
    byId(labelId).textContent = text;
  }

  async function watch(runId) {
    analysis.classList.remove('hidden');
    for (;;) {
      const run = await api(`/api/v1/runs/${encodeURIComponent(runId)}`);
      const frac = run.status === 'done' ? 1 : run.progress || 0;
      setBar(analysisBar, 'analysis-label', frac, `${statusLabel(run.status, run.stage)} · ${pct(frac)}`, run.status);
      if (run.status === 'done') {
        replace(result, el('div', { class: 'message ok', id: 'upload-done' }, 'Analysis finished. ',
          el('a', { href: `/runs/${encodeURIComponent(runId)}`, id: 'open-run' }, `Open run #${runId}`)));
        return;
      }
      if (run.status === 'failed') {
        replace(result, errorBox('The analysis failed.', run.error || 'no message'),
          el('a', { href: `/runs/${encodeURIComponent(runId)}` }, `Run #${runId}`));
        return;
      }
      replace(result, el('div', { class: 'message info' }, 'Analysing: ', statusChip(run.status, run.stage)));
      await new Promise((r) => setTimeout(r, POLL_MS));
    }
  }

  form.addEventListener('submit', async (ev) => {
    ev.preventDefault();
    if (!file) return;
    submit.disabled = true;
    replace(result);
    analysis.classList.add('hidden');
    transfer.classList.remove('hidden');
    setBar(transferBar, 'transfer-label', 0, 'starting…');
    try {
      const { body } = await uploadRun(file, metadata(), (loaded, total) =>
        setBar(transferBar, 'transfer-label', loaded / total, `${(loaded / 1e6).toFixed(2)} of ${(total / 1e6).toFixed(2)} MB · ${pct(loaded / total)}`));
      setBar(transferBar, 'transfer-label', 1, 'transferred', 'done');
      if (body.duplicate) {
        replace(result, el('div', { class: 'message info', id: 'upload-duplicate' },
          'This file was uploaded before; showing the existing run. ',
          el('a', { href: `/runs/${encodeURIComponent(body.id)}` }, `Run #${body.id}`)));
      }
      await watch(body.id);
    } catch (err) {
      setBar(transferBar, 'transfer-label', 1, err.status === 0 ? 'transfer failed' : `refused by the service (HTTP ${err.status})`, 'failed');
      const title = err.status === 422 ? 'The file was rejected.'
        : err.status === 413 ? 'The file is too large.'
          : err.status === 403 ? 'Not allowed.' : 'Upload failed.';
      replace(result, errorBox(title, err.message));
      result.firstChild.id = 'upload-error';
    } finally {
      submit.disabled = !file;
    }
  });
});
