// Times with their zone, on every page. Two kinds of time are shown:
//  - when a run was recorded: in the UTC offset its metadata gave (the API's `started_at_utc_offset`),
//    i.e. the local time of the recording, e.g. "2026-12-01 08:05 UTC+09:00"; in UTC, said so, when the
//    recording named no zone;
//  - when something happened on the service (upload, analysis): in this browser's time zone, with its
//    offset, e.g. "2026-12-17 13:29 UTC+09:00"; the tooltip names the zone and gives UTC.
// Every time is written "YYYY-MM-DD HH:MM" followed by its zone; the pieces never wrap (class "ts").

import { el } from './dom.js';

const MINUTE_MS = 60_000;

/** Minutes east of UTC from "+09:00", "-0530", "Z"; null when absent or unreadable. */
export function parseOffset(text) {
  if (text === null || text === undefined || text === '') return null;
  if (text === 'Z' || text === 'z') return 0;
  const m = String(text).match(/^([+-])(\d{2}):?(\d{2})$/);
  if (!m) return null;
  const minutes = Number(m[2]) * 60 + Number(m[3]);
  return m[1] === '-' ? -minutes : minutes;
}

/** "UTC+09:00", "UTC−05:30", "UTC" for a zero offset. */
export function offsetLabel(minutes) {
  if (!minutes) return 'UTC';
  const a = Math.abs(minutes);
  const p = (n) => String(n).padStart(2, '0');
  return `UTC${minutes < 0 ? '−' : '+'}${p(Math.floor(a / 60))}:${p(a % 60)}`;
}

/** The browser's IANA zone name (e.g. "Europe/Berlin"), or "" when the browser does not say. */
export function browserZoneName() {
  try { return Intl.DateTimeFormat().resolvedOptions().timeZone || ''; } catch { return ''; }
}

/** This browser's offset (minutes east of UTC) at the instant `ms` (daylight saving changes it). */
export function browserOffset(ms = Date.now()) {
  return -new Date(ms).getTimezoneOffset();
}

/** Wall-clock "YYYY-MM-DD HH:MM" of instant `ms` at `offsetMin` east of UTC. */
export function wallClock(ms, offsetMin, seconds = false) {
  const d = new Date(ms + offsetMin * MINUTE_MS);
  const p = (n) => String(n).padStart(2, '0');
  const base = `${d.getUTCFullYear()}-${p(d.getUTCMonth() + 1)}-${p(d.getUTCDate())} ${p(d.getUTCHours())}:${p(d.getUTCMinutes())}`;
  return seconds ? `${base}:${p(d.getUTCSeconds())}` : base;
}

/** ISO-like wall-clock string without zone ("2026-12-01T08:05:00") for chart axes in a given offset. */
export function axisTime(iso, offsetMin) {
  const ms = Date.parse(iso);
  if (!Number.isFinite(ms)) return null;
  return wallClock(ms, offsetMin, true).replace(' ', 'T');
}

function parts(iso, kind, offsetText) {
  const ms = Date.parse(iso);
  if (!iso || !Number.isFinite(ms)) return null;
  let offset;
  let note;
  if (kind === 'recorded') {
    const given = parseOffset(offsetText);
    offset = given ?? 0;
    note = given === null ? 'the recording named no time zone: shown in UTC' : 'local time of the recording';
  } else {
    offset = browserOffset(ms);
    const zone = browserZoneName();
    note = `your browser's time zone${zone ? ` (${zone})` : ''}`;
  }
  const text = wallClock(ms, offset);
  const zone = offsetLabel(offset);
  const title = `${text} ${zone}, ${note}${offset ? `; ${wallClock(ms, 0)} UTC` : ''}`;
  return { text, zone, title, ms, offset };
}

/**
 * A time as text with its zone: "2026-12-01 08:05 UTC+09:00"; "–" when absent.
 * @param {string|null} iso instant (ISO 8601 with offset, as the API sends)
 * @param {object} [o] {kind: 'recorded'|'service' (default), offset: the recorded UTC offset text}
 */
export function timeText(iso, o = {}) {
  const p = parts(iso, o.kind || 'service', o.offset);
  return p ? `${p.text} ${p.zone}` : '–';
}

/** The date part of timeText in the same zone ("2026-12-01"). */
export function dateText(iso, o = {}) {
  const p = parts(iso, o.kind || 'service', o.offset);
  return p ? p.text.slice(0, 10) : '–';
}

/**
 * A <time> element: wall-clock text, its zone in a smaller span, the zone's explanation as tooltip;
 * never wraps inside the date or the time.
 */
export function timeEl(iso, o = {}) {
  const p = parts(iso, o.kind || 'service', o.offset);
  if (!p) return el('span', { class: 'muted' }, o.missing || '–');
  // Date+time and zone are each unbreakable; a narrow column may put the zone on the next line.
  return el('time', { class: 'ts', datetime: new Date(p.ms).toISOString(), title: p.title },
    el('span', { class: 'ts-dt' }, p.text), ' ', el('span', { class: 'tz' }, p.zone));
}

/** Recording time of a run summary (API RunSummary): in the zone the recording gave. */
export function recordedEl(run, missing = 'not in the metadata') {
  return timeEl(run.started_at, { kind: 'recorded', offset: run.started_at_utc_offset, missing });
}

/** Seconds as "0.4 s", "12 s", "3 min 05 s". */
export function duration(seconds) {
  if (seconds === null || seconds === undefined || !Number.isFinite(seconds)) return '–';
  if (seconds < 10) return `${seconds.toFixed(1)}\u00a0s`;
  if (seconds < 60) return `${Math.round(seconds)}\u00a0s`;
  const m = Math.floor(seconds / 60);
  return `${m}\u00a0min ${String(Math.round(seconds - 60 * m)).padStart(2, '0')}\u00a0s`;
}

/**
 * When a run of a history / latest item (API: run_started_at, run_recorded_at, run_started_at_utc_offset)
 * was recorded, as text: the recording time in its zone, or "uploaded …" when the recording gave none
 * (run_started_at is then the upload time).
 */
export function itemTimeText(item) {
  if (item.run_recorded_at === null) return `uploaded ${timeText(item.run_started_at)}`;
  return timeText(item.run_started_at, { kind: 'recorded', offset: item.run_started_at_utc_offset });
}

/** The element form of itemTimeText. */
export function itemTimeEl(item) {
  if (item.run_recorded_at === null) return el('span', {}, 'uploaded ', timeEl(item.run_started_at));
  return timeEl(item.run_started_at, { kind: 'recorded', offset: item.run_started_at_utc_offset });
}
