// Vehicle calibration on the run page (issue 14): fitted against preset parameters with their 95 %
// intervals, the car-body modes (frequency, damping ratio) with intervals, whether the calibration was
// used and why, a warning when the data contradict the preset or the run contradicts its vehicle, and
// the engineer's pin / accept / reject of the vehicle's calibration. Data: GET /api/v1/runs/{id}/calibration.

import { api, hasRole } from './api.js';
import { el, replace, table, emptyRow } from './dom.js';
import { num } from './format.js';
import { errorBox, warnBox } from './notices.js';

const CHANNEL_NAMES = { vertical: 'Vertical', lateral: 'Lateral' };

/** Engineering notation with 3 significant digits (N/m, N s/m, kg m^2 all span 1e3..1e7). */
function sig(value) {
  if (value === null || value === undefined || !Number.isFinite(Number(value))) return '–';
  return Number(value).toPrecision(3);
}

function interval(iv, fmt) {
  return Array.isArray(iv) && iv.length === 2 ? `${fmt(iv[0])} … ${fmt(iv[1])}` : '–';
}

function parameterTable(channel, params) {
  const t = table([{ label: 'Parameter' }, { label: 'Preset', num: true }, { label: 'Fitted', num: true },
    { label: '95 % interval', num: true }, { label: 'Factor', num: true }], `calibration-params-${channel}`);
  if (!params.length) t.tbody.appendChild(emptyRow(5, 'no parameters fitted'));
  for (const p of params) {
    t.tbody.appendChild(el('tr', { class: p.identified ? null : 'muted', dataset: { key: p.key } },
      el('td', {}, p.label, p.identified ? null : el('span', { class: 'muted', title: 'the data barely inform it: the prior (the preset ± 65 %) dominates' }, ' (prior)')),
      el('td', { class: 'num' }, sig(p.preset)), el('td', { class: 'num' }, sig(p.fitted)),
      el('td', { class: 'num' }, interval(p.interval95, sig)),
      el('td', { class: 'num' }, `×${num(p.multiplier, 2)}`)));
  }
  return t.wrap;
}

function modeTable(channel, modes) {
  const t = table([{ label: 'Mode' }, { label: 'Preset Hz', num: true }, { label: 'Fitted Hz', num: true },
    { label: '95 % interval Hz', num: true }, { label: 'Preset ζ', num: true }, { label: 'Fitted ζ', num: true },
    { label: '95 % interval ζ', num: true }], `calibration-modes-${channel}`);
  if (!modes.length) t.tbody.appendChild(emptyRow(7, 'no oscillatory car-body mode'));
  const f3 = (v) => num(v, 3);
  for (const m of modes) {
    t.tbody.appendChild(el('tr', { dataset: { mode: m.mode } },
      el('td', {}, m.mode), el('td', { class: 'num' }, f3(m.preset_frequency_hz)),
      el('td', { class: 'num' }, f3(m.frequency_hz)), el('td', { class: 'num' }, interval(m.frequency_interval95_hz, f3)),
      el('td', { class: 'num' }, f3(m.preset_damping_ratio)), el('td', { class: 'num' }, f3(m.damping_ratio)),
      el('td', { class: 'num' }, interval(m.damping_interval95, f3))));
  }
  return t.wrap;
}

function decisionButtons(info, user, onDone) {
  if (!info.vehicle_id || !info.vehicle_version || !hasRole(user, 'engineer')) return null;
  const box = el('div', { class: 'actions', id: 'calibration-actions' });
  const note = el('span', { class: 'muted', id: 'calibration-decision' },
    `Vehicle ${info.vehicle_id}: calibration version ${info.vehicle_version} (${info.vehicle_status})`);
  for (const [action, label] of [['accept', 'Accept'], ['pin', 'Pin'], ['reject', 'Reject']]) {
    const b = el('button', { type: 'button', id: `calibration-${action}` }, label);
    b.addEventListener('click', async () => {
      b.disabled = true;
      try {
        await api(`/api/v1/vehicles/${encodeURIComponent(info.vehicle_id)}/calibration/${action}`,
          { method: 'POST', json: {} });
        await onDone();
      } catch (err) {
        box.appendChild(errorBox(`${label} was refused.`, err.message));
        b.disabled = false;
      }
    });
    box.appendChild(b);
  }
  return el('div', {}, note, box);
}

/**
 * The calibration panel of a run (filled asynchronously).
 * @param {string|number} runId
 * @param {object} user the logged-in user (roles decide the action buttons)
 * @returns {HTMLElement}
 */
export function calibrationPanel(runId, user) {
  const panel = el('section', { class: 'panel', id: 'calibration-panel' },
    el('h2', {}, 'Vehicle calibration'), el('p', { class: 'muted' }, 'Loading…'));
  async function load() {
    let info;
    try {
      info = await api(`/api/v1/runs/${encodeURIComponent(runId)}/calibration`);
    } catch (err) {
      replace(panel, el('h2', {}, 'Vehicle calibration'), errorBox('The calibration could not be loaded.', err.message));
      return;
    }
    const c = info.analysis || {};
    const parts = [el('h2', {}, 'Vehicle calibration')];
    if (c.used && c.mode !== 'pinned') {
      const w = warnBox('The data contradict the named vehicle preset.', (info.warnings && info.warnings[0]) || c.reason || '');
      w.id = 'calibration-warning';
      parts.push(w);
    }
    if (info.contradicts_vehicle) {
      const x = errorBox('This run contradicts its vehicle\u2019s calibration',
        'A phone moved to another car, or a different load? The run is left out of the vehicle\u2019s pooled calibration.');
      x.id = 'calibration-contradiction';
      parts.push(x);
    }
    parts.push(el('p', { id: 'calibration-status' },
      c.used ? `Analysed with the calibrated vehicle (${c.mode || 'preset'} prior).` : 'Analysed with the vehicle as named.',
      ' ', el('span', { class: 'muted' }, c.reason || '')));
    for (const [ch, d] of Object.entries(c.channels || {})) {
      parts.push(el('h3', {}, `${CHANNEL_NAMES[ch] || ch}: ${d.used ? 'calibration used' : 'preset kept'}`,
        el('span', { class: 'muted' }, ` — likelihood ratio ${num(d.lr_statistic, 1)} (threshold ${num(d.threshold, 1)})`)));
      parts.push(parameterTable(ch, d.parameters || []));
      parts.push(modeTable(ch, d.modes || []));
    }
    if (c.mass_reference) parts.push(el('p', { class: 'muted' }, `Masses and stiffnesses are relative to the ${c.mass_reference}.`));
    parts.push(decisionButtons(info, user, load));
    replace(panel, ...parts);
  }
  load();
  return panel;
}
