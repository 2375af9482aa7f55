// A line's alerts on its map page: the records (sent / failed, attempts, latency) for everybody, the
// configuration (webhooks, e-mail, levels, deduplication, retries) and a test message for admins.

import { api, hasRole } from './api.js';
import { el, table, emptyRow, replace } from './dom.js';
import { chainage, num } from './format.js';
import { errorBox } from './notices.js';
import { timeText } from './times.js';
import { chip } from './levels.js';

const enc = encodeURIComponent;

function recordsTable(items, lineCode, order) {
  const cols = [{ label: 'When' }, { label: 'What' }, { label: 'Level' }, { label: 'Where (km+m)', num: true },
    { label: 'Target' }, { label: 'Outcome' }, { label: 'Tries', num: true }, { label: 'Latency', num: true }];
  const t = table(cols, 'alert-records');
  if (!items.length) t.tbody.appendChild(emptyRow(cols.length, 'No alerts sent for this line yet.'));
  for (const r of items) {
    const section = r.fields && r.fields.section;
    const where = section
      ? el('a', { href: `/lines/${enc(lineCode)}/sections/${enc(section)}${r.kind === 'exceedance' ? `#at=${r.location_m.toFixed(1)}` : ''}` },
        r.kind === 'exceedance' ? chainage(r.location_m) : section)
      : (r.kind === 'test' ? '–' : chainage(r.location_m));
    t.tbody.appendChild(el('tr', { dataset: { status: r.status, kind: r.kind } },
      el('td', {}, timeText(r.created_at)),
      el('td', { title: r.text }, r.kind === 'exceedance' ? `${r.channel} ${r.measure}` : r.kind.replace('_', ' ')),
      el('td', {}, r.kind === 'test' ? '–' : chip(r.level, { order })),
      el('td', { class: 'num' }, where),
      el('td', { class: 'mono' }, r.target),
      el('td', {}, el('span', { class: `chip ${r.status === 'sent' ? 'ok' : 'urgent'}` }, r.status), r.error ? el('div', { class: 'muted' }, r.error) : null),
      el('td', { class: 'num' }, String(r.attempts)),
      el('td', { class: 'num' }, r.latency_s === null ? '–' : `${num(r.latency_s, 2)} s`)));
  }
  return t.wrap;
}

const lines = (text) => text.split(/[\n,]+/).map((s) => s.trim()).filter(Boolean);

function configForm(lineCode, cfgOut, onSaved) {
  const c = cfgOut.config;
  const field = (id, label, input, hint) => el('div', { class: 'field' }, el('label', { for: id }, label), input, hint ? el('div', { class: 'hint' }, hint) : null);
  const enabled = el('input', { type: 'checkbox', id: 'alert-enabled', checked: cfgOut.configured ? c.enabled : true });
  const hooks = el('textarea', { id: 'alert-webhooks', rows: 2 });
  hooks.value = (c.webhook_urls || []).join('\n');
  const mails = el('textarea', { id: 'alert-emails', rows: 2 });
  mails.value = (c.email_to || []).join('\n');
  const urgent = el('input', { type: 'text', id: 'alert-urgent-levels', value: (c.urgent_levels || []).join(', ') });
  const sections = el('input', { type: 'text', id: 'alert-section-levels', value: (c.section_levels || []).join(', ') });
  const dedup = el('input', { type: 'number', id: 'alert-dedup', value: c.dedup_m, min: 0, step: 1 });
  const attempts = el('input', { type: 'number', id: 'alert-attempts', value: c.max_attempts, min: 1, max: 10 });
  const backoff = el('input', { type: 'number', id: 'alert-backoff', value: c.backoff_s, min: 0, step: 0.5 });
  const msg = el('div', { id: 'alert-config-msg' });
  const save = el('button', { type: 'button', class: 'primary', id: 'alert-save' }, 'Save alert configuration');
  const test = el('button', { type: 'button', id: 'alert-test' }, 'Send a test alert');
  save.addEventListener('click', async () => {
    save.disabled = true;
    try {
      const body = { enabled: enabled.checked, webhook_urls: lines(hooks.value), email_to: lines(mails.value),
        urgent_levels: lines(urgent.value).length ? lines(urgent.value) : null, section_levels: lines(sections.value),
        dedup_m: Number(dedup.value), max_attempts: Number(attempts.value), backoff_s: Number(backoff.value),
        timeout_s: c.timeout_s };
      await api(`/api/v1/lines/${enc(lineCode)}/alerts/config`, { method: 'PUT', json: body });
      replace(msg, el('div', { class: 'message ok' }, 'Saved.'));
      onSaved();
    } catch (err) {
      replace(msg, errorBox('Not saved.', err.message));
    } finally { save.disabled = false; }
  });
  test.addEventListener('click', async () => {
    test.disabled = true;
    try {
      const recs = await api(`/api/v1/lines/${enc(lineCode)}/alerts/test`, { method: 'POST' });
      replace(msg, el('div', { class: 'message info' }, recs.map((r) => `${r.target}: ${r.status}${r.error ? ` (${r.error})` : ''}`).join('; ')));
      onSaved();
    } catch (err) {
      replace(msg, errorBox('Test not sent.', err.message));
    } finally { test.disabled = false; }
  });
  return el('fieldset', { id: 'alert-config' }, el('legend', {}, 'Alert configuration (admin)'),
    el('div', { class: 'form-grid' },
      field('alert-enabled', 'Enabled', enabled),
      field('alert-webhooks', 'Webhook URLs (one per line)', hooks, 'Slack / Mattermost / Teams incoming webhooks or any JSON receiver'),
      field('alert-emails', 'E-mail recipients', mails, cfgOut.smtp_configured ? 'through the configured SMTP server' : 'no SMTP server configured (TRACKSCOPE_SMTP_HOST)'),
      field('alert-urgent-levels', 'Levels that alert', urgent, 'empty: the most severe level of each table'),
      field('alert-section-levels', 'Section condition rising to', sections, 'e.g. maintenance, urgent; empty: never'),
      field('alert-dedup', 'Deduplicate within (m)', dedup),
      field('alert-attempts', 'Tries per target', attempts),
      field('alert-backoff', 'First retry after (s, doubling)', backoff)),
    el('div', { class: 'actions' }, save, test), msg);
}

/**
 * The alerts panel of a line.
 * @param {string} lineCode
 * @param {object} user
 * @param {string[]} order the line's level order
 */
export function alertsPanel(lineCode, user, order) {
  const records = el('div', { id: 'alert-records-box' });
  const config = el('div', { id: 'alert-config-box' });
  const panel = el('section', { class: 'panel', id: 'alerts-panel' },
    el('div', { class: 'panel-head' }, el('h2', {}, 'Alerts'),
      el('span', { class: 'plot-note' }, 'urgent exceedances and section conditions, deduplicated per location and level')),
    config, records);
  async function loadRecords() {
    try {
      const res = await api('/api/v1/alerts', { params: { line: lineCode, limit: 50 } });
      replace(records, recordsTable(res.items || [], lineCode, order),
        res.total > (res.items || []).length ? el('p', { class: 'muted' }, `newest 50 of ${res.total}`) : null);
    } catch (err) { replace(records, errorBox('Alert records could not be loaded.', err.message)); }
  }
  (async () => {
    if (hasRole(user, 'admin')) {
      try {
        const cfg = await api(`/api/v1/lines/${enc(lineCode)}/alerts/config`);
        replace(config, configForm(lineCode, cfg, loadRecords));
      } catch (err) { replace(config, errorBox('Alert configuration could not be loaded.', err.message)); }
    }
    await loadRecords();
  })();
  return panel;
}
