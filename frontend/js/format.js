// Units and number formatting, used on every page so the dashboard reads the same everywhere.
// Chainage uses the railway convention km+m with one decimal: 12345.6 m -> "12+345.6".

/**
 * Chainage (m) as km+m, e.g. 12345.64 -> "12+345.6".
 * A chainage before the line's origin carries a minus sign (U+2212) before the whole km+m:
 * -20 -> "−0+020.0" (20 m before 0+000). A value that rounds to zero is "0+000.0", never "−0+000.0".
 * @param {number|null} chainageM
 * @param {number} [decimals=1]
 */
export function chainage(chainageM, decimals = 1) {
  if (chainageM === null || chainageM === undefined || !Number.isFinite(chainageM)) return '–';
  const scale = 10 ** decimals;
  const total = Math.round(Math.abs(chainageM) * scale) / scale; // round first so 999.96 -> 1+000.0
  const sign = chainageM < 0 && total > 0 ? '−' : '';
  const km = Math.floor(total / 1000 + 1e-9);
  const m = total - km * 1000;
  const mText = m.toFixed(decimals).padStart(decimals > 0 ? 4 + decimals : 3, '0');
  return `${sign}${km}+${mText}`;
}

/** A chainage window "0+000.0 – 0+750.0 (750.0 m)". */
export function chainageRange(loM, hiM) {
  return `${chainage(loM)} – ${chainage(hiM)} (${length(hiM - loM)})`;
}

/** Millimetres with unit: 3.456 -> "3.5 mm" (signed when `signed`). */
export function mm(value, decimals = 1, signed = false) {
  if (value === null || value === undefined || !Number.isFinite(value)) return '–';
  const s = value.toFixed(decimals);
  return `${signed && value > 0 ? '+' : ''}${s}\u00a0mm`;
}

/** Length in m ("12.3 m") or km ("1.25 km") when long. */
export function length(valueM) {
  if (valueM === null || valueM === undefined || !Number.isFinite(valueM)) return '–';
  if (Math.abs(valueM) >= 1000) return `${(valueM / 1000).toFixed(2)}\u00a0km`;
  return `${valueM.toFixed(1)}\u00a0m`;
}

/** Kilometres with unit. */
export function km(valueKm, decimals = 2) {
  if (valueKm === null || valueKm === undefined || !Number.isFinite(valueKm)) return '–';
  return `${valueKm.toFixed(decimals)}\u00a0km`;
}

/** Speed in km/h. */
export function kmh(value) {
  if (value === null || value === undefined || !Number.isFinite(value)) return '–';
  return `${value.toFixed(0)}\u00a0km/h`;
}

/** Plain number or dash. */
export function num(value, decimals = 2) {
  if (value === null || value === undefined || !Number.isFinite(value)) return '–';
  return value.toFixed(decimals);
}

/** Percentage (0..1 -> "45 %"). */
export function pct(fraction) {
  if (fraction === null || fraction === undefined || !Number.isFinite(fraction)) return '–';
  return `${Math.round(fraction * 100)}\u00a0%`;
}

// ---------------------------------------------------------------- chainage axis ticks

const NICE_STEPS_M = [0.5, 1, 2, 5, 10, 20, 25, 50, 100, 200, 250, 500, 1000, 2000, 2500, 5000, 10000, 20000, 50000];

/**
 * Tick positions and km+m labels for a chainage axis spanning [lo, hi] m.
 * @returns {{tickvals:number[], ticktext:string[]}}
 */
export function chainageTicks(lo, hi, target = 8) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi) || hi <= lo) return { tickvals: [], ticktext: [] };
  const raw = (hi - lo) / Math.max(2, target);
  const step = NICE_STEPS_M.find((s) => s >= raw) || NICE_STEPS_M[NICE_STEPS_M.length - 1];
  const decimals = step < 1 ? 1 : 0;
  const tickvals = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) tickvals.push(Math.round(v * 10) / 10);
  return { tickvals, ticktext: tickvals.map((v) => chainage(v, decimals)) };
}

/** code -> display name lookup from a line's stations [{code, name}] (falls back to the code). */
export function stationNamer(stations) {
  const names = new Map((stations || []).filter((s) => s && typeof s === 'object').map((s) => [s.code, s.name || s.code]));
  return (code) => (code === null || code === undefined ? '?' : names.get(code) || String(code));
}
