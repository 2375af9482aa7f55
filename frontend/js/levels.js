// Tolerance levels -> condition chips and plot colours.
// A line defines its own level names (docs/lines-references-curves.md); the dashboard shows four
// condition classes: ok < target < maintenance < urgent. Known synonyms (EN 13848 alert /
// intervention / immediate action) map onto them; other names map by their rank in the line's table.

import { el } from './dom.js';

export const CONDITIONS = ['ok', 'target', 'maintenance', 'urgent'];

export const COLORS = {
  ok: '#2e7d32',
  target: '#d4a000',
  maintenance: '#e65100',
  urgent: '#c62828',
  none: '#9aa3af',
  unchecked: '#7f95b3', // analysed, but the line has no tolerance table
};

const SYNONYMS = {
  ok: 'ok', none: 'ok', good: 'ok',
  target: 'target', alert: 'target', al: 'target', watch: 'target', plan: 'target',
  maintenance: 'maintenance', intervention: 'maintenance', il: 'maintenance', repair: 'maintenance',
  urgent: 'urgent', immediate: 'urgent', immediate_action: 'urgent', ial: 'urgent', critical: 'urgent',
  speed_restriction: 'urgent',
};

/**
 * Condition class of a level name.
 * @param {string|null} level
 * @param {string[]} [order] the line's level names from least to most severe
 * @returns {'ok'|'target'|'maintenance'|'urgent'}
 */
export function condition(level, order = []) {
  if (level === null || level === undefined || level === '') return 'ok';
  const key = String(level).toLowerCase().replace(/[\s-]+/g, '_');
  if (SYNONYMS[key]) return SYNONYMS[key];
  const i = order.indexOf(level);
  if (i >= 0 && order.length) {
    // Spread the line's levels over target..urgent.
    const k = order.length === 1 ? 3 : 1 + Math.round((i * 2) / (order.length - 1));
    return CONDITIONS[Math.min(3, k)];
  }
  return 'maintenance';
}

/** Numeric severity for sorting: ok 0 .. urgent 3. */
export function severity(level, order = []) {
  return CONDITIONS.indexOf(condition(level, order));
}

/** Colour of a level for plots. */
export function color(level, order = []) {
  return COLORS[condition(level, order)];
}

/**
 * A chip for a section's/run's condition.
 * @param {string|null} level worst level (null = no exceedance)
 * @param {object} [opts] {order, noData}
 */
export function chip(level, opts = {}) {
  if (opts.noData) return el('span', { class: 'chip', title: 'no analysed run yet' }, 'no data');
  const c = condition(level, opts.order || []);
  const label = level ? String(level) : 'ok';
  return el('span', { class: `chip ${c}`, title: `condition: ${c}` }, label);
}

/** What the analysis is doing in each pipeline stage (docs/api.md), in pipeline order. */
export const STAGE_LABELS = {
  parse: 'parsing', orient: 'orienting', distance: 'distance', filter: 'filtering', sections: 'sections',
};
export const STAGES = Object.keys(STAGE_LABELS);

/** What each stage does, for the stage list of the upload and run pages. */
export const STAGE_HELP = {
  parse: 'read and check the log',
  orient: 'sensor tilt and sign convention',
  distance: 'speed and distance, stops',
  filter: 'Kalman filter and smoother: the profiles',
  sections: 'versines, SD, PSD, tolerances, sections',
};

const KIND_LABELS = { versine_10m: '10 m versine', sd_200m: '200 m SD', sd_200: '200 m SD' };

/** Readable name of an exceedance quantity ("versine_10m" -> "10 m versine"); unknown kinds as sent. */
export function kindLabel(kind) {
  if (!kind) return '–';
  if (KIND_LABELS[kind]) return KIND_LABELS[kind];
  const m = String(kind).match(/^(versine|sd)_(\d+)m?$/i);
  if (m) return m[1].toLowerCase() === 'sd' ? `${m[2]} m SD` : `${m[2]} m versine`;
  return String(kind).replace(/_/g, ' ');
}

/** Human label of a run's state: queued, parsing, filtering, ..., done, failed. */
export function statusLabel(status, stage) {
  if (status === 'running') return stage ? (STAGE_LABELS[stage] || stage) : 'running';
  return String(status || 'unknown');
}

/** Chip for a run status. */
export function statusChip(status, stage) {
  const label = statusLabel(status, stage);
  return el('span', { class: `chip status-${status}`, dataset: { status: status || '' } }, label);
}

/**
 * Read a line's tolerance table (the JSON form of trackscope.track.tolerances.ToleranceTable:
 * {name, source, illustrative, level_order, notes, levels: [{name, limit_mm, kind, channel,
 * speed_band_kmh, applies_to}]}).
 * @returns {{flat: Array<{channel, kind, level, threshold_mm, speed_band_kmh, applies_to}>,
 *            order: string[], illustrative: boolean, name: string, source: string, notes: string}}
 */
export function parseTolerances(tol) {
  const out = { flat: [], order: [], illustrative: false, name: '', source: '', notes: '' };
  if (!tol || typeof tol !== 'object' || !Array.isArray(tol.levels)) return out;
  for (const row of tol.levels) {
    const v = Number(row && row.limit_mm);
    if (!row || !Number.isFinite(v)) continue;
    out.flat.push({
      channel: String(row.channel), kind: String(row.kind), level: String(row.name), threshold_mm: Math.abs(v),
      speed_band_kmh: row.speed_band_kmh || null, applies_to: row.applies_to || 'any',
    });
  }
  out.order = Array.isArray(tol.level_order) && tol.level_order.length
    ? tol.level_order.map(String) : [...new Set(out.flat.map((t) => t.level))];
  out.illustrative = !!tol.illustrative;
  out.name = String(tol.name || '');
  out.source = String(tol.source || '');
  out.notes = String(tol.notes || '');
  return out;
}
