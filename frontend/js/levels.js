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

/** What the analysis is doing in each pipeline stage (docs/api.md). */
export const STAGE_LABELS = {
  parse: 'parsing', orient: 'orienting', distance: 'distance', filter: 'filtering', sections: 'sections',
};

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
 * Flatten a line's tolerance table into [{channel, kind, level, threshold_mm}].
 * Accepts the shapes the line definition may use:
 *  - a list of {channel, kind|quantity, level, threshold_mm|limit_mm}
 *  - {kind: {channel: {level: mm}}} or {kind: {level: mm}} (both channels)
 *  - {levels: [...], ...} wrappers
 * @returns {Array<{channel:string, kind:string, level:string, threshold_mm:number}>}
 */
export function flattenTolerances(tol) {
  const out = [];
  const push = (channel, kind, level, mmValue) => {
    const v = Number(mmValue);
    if (!Number.isFinite(v)) return;
    for (const ch of channel ? [channel] : ['vertical', 'lateral']) {
      out.push({ channel: ch, kind: kind || 'versine_10m', level: String(level), threshold_mm: Math.abs(v) });
    }
  };
  const walk = (node, kind, channel) => {
    if (node === null || node === undefined) return;
    if (Array.isArray(node)) {
      for (const item of node) {
        if (item && typeof item === 'object' && ('level' in item || 'name' in item)) {
          const thr = item.threshold_mm ?? item.limit_mm ?? item.mm ?? item.value ?? item.threshold;
          if (thr !== undefined && typeof thr !== 'object') {
            push(item.channel ?? channel, item.kind ?? item.quantity ?? kind, item.level ?? item.name, thr);
          } else {
            walk(item.limits ?? item.thresholds ?? item, item.kind ?? kind, item.channel ?? channel);
          }
        } else if (item && typeof item === 'object') {
          walk(item, item.kind ?? kind, item.channel ?? channel);
        }
      }
      return;
    }
    if (typeof node !== 'object') return;
    for (const [key, value] of Object.entries(node)) {
      if (key === 'vertical' || key === 'lateral') walk(value, kind, key);
      else if (typeof value === 'number') push(channel, kind, key, value);
      else if (value && typeof value === 'object') {
        const isKind = /versine|mco|chord|sd|profile|level|alignment/i.test(key) && !(key in SYNONYMS);
        walk(value, isKind ? key : kind, channel);
      }
    }
  };
  walk(tol, null, null);
  return out;
}

/** Level names from least to most severe, from a flattened tolerance list (by threshold). */
export function levelOrder(flat) {
  const best = new Map();
  for (const t of flat) best.set(t.level, Math.min(best.get(t.level) ?? Infinity, t.threshold_mm));
  return [...best.entries()].sort((a, b) => a[1] - b[1]).map(([name]) => name);
}
