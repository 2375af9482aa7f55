// Lines overview: every line with its sections (station to station), the latest condition of each
// section, and a chainage strip of the whole line with the exceedances of the latest results.

import { api } from './api.js';
import { el, table, emptyRow, errorBox } from './dom.js';
import { chainage, length, num, date, stationNamer } from './format.js';
import { chip, parseTolerances, COLORS, CONDITIONS } from './levels.js';
import { startPage } from './layout.js';
import { renderStrip } from './plots.js';
import { lineConditionBlock } from './condition.js';

function sectionHref(line, section, atM) {
  const base = `/lines/${encodeURIComponent(line.code)}/sections/${encodeURIComponent(section.code)}`;
  return atM === undefined ? base : `${base}#at=${atM.toFixed(1)}`;
}

function legend() {
  return el('div', { class: 'legend-inline strip-legend' },
    CONDITIONS.map((c) => el('span', {}, el('span', { class: 'swatch', style: { background: COLORS[c] } }), c)),
    el('span', {}, el('span', { class: 'swatch', style: { background: COLORS.none, opacity: 0.5 } }), 'no data'),
    el('span', {}, '▼ exceedance (latest run per section; click to open)'));
}

function sectionsTable(line, order) {
  const name = stationNamer(line.stations);
  const cols = [
    { label: 'Section' }, { label: 'Chainage (km+m)', num: true }, { label: 'Length', num: true }, { label: 'Condition' },
    { label: 'SD 200 m max V / L (mm)', num: true, title: 'largest 200 m standard deviation, vertical / lateral' },
    { label: 'FRA class V / L', num: true }, { label: 'Max |versine| V / L (mm)', num: true },
    { label: 'Exceedances', num: true }, { label: 'Newest run' },
  ];
  const t = table(cols, `sections-${line.code}`);
  if (!(line.sections || []).length) t.tbody.appendChild(emptyRow(cols.length, 'This line has no sections.'));
  for (const s of line.sections || []) {
    const L = s.latest;
    const fra = (L && L.fra_class) || {};
    const mv = (L && L.max_abs_versine_mm) || {};
    t.tbody.appendChild(el('tr', { dataset: { section: s.code } },
      el('td', {}, el('a', { href: sectionHref(line, s) }, `${name(s.from_station)} → ${name(s.to_station)}`),
        el('div', { class: 'muted mono' }, s.code)),
      el('td', { class: 'num' }, `${chainage(s.start_m)} – ${chainage(s.end_m)}`),
      el('td', { class: 'num' }, length(s.end_m - s.start_m)),
      el('td', {}, L ? chip(L.worst_level, { order }) : chip(null, { noData: true })),
      el('td', { class: 'num' }, L ? `${num(L.sd_max_vertical_mm, 2)} / ${num(L.sd_max_lateral_mm, 2)}` : '–'),
      el('td', { class: 'num' }, L ? `${fra.vertical ?? '–'} / ${fra.lateral ?? '–'}` : '–'),
      el('td', { class: 'num' }, L ? `${num(mv.vertical, 1)} / ${num(mv.lateral, 1)}` : '–'),
      el('td', { class: 'num' }, L ? String(L.n_exceedances ?? '–') : '–'),
      el('td', {}, L ? el('a', { href: `/runs/${encodeURIComponent(L.run_id)}` }, date(L.run_started_at)) : '–')));
  }
  return t.wrap;
}

async function lineCard(line) {
  const strip = el('div', { class: 'plot plot-strip', id: `strip-${line.code}` });
  const card = el('section', { class: 'panel line-card', dataset: { line: line.code } },
    el('div', { class: 'panel-head' },
      el('h2', {}, line.name ? `${line.code} · ${line.name}` : line.code),
      el('span', { class: 'muted' }, `${length(line.length_m)} · ${(line.sections || []).length} sections`),
      el('div', { class: 'actions' }, el('a', { class: 'button', href: `/runs?line=${encodeURIComponent(line.code)}` }, 'Runs on this line'))),
    strip, legend(), el('div', { style: { height: '8px' } }));
  let order = [];
  let exceedances = [];
  try {
    const [detail, exc] = await Promise.all([
      api(`/api/v1/lines/${encodeURIComponent(line.code)}`),
      api(`/api/v1/lines/${encodeURIComponent(line.code)}/exceedances`),
    ]);
    order = parseTolerances(detail && detail.tolerances).order;
    exceedances = Array.isArray(exc) ? exc : (exc && exc.items) || [];
  } catch (err) {
    card.appendChild(errorBox('Exceedances of this line could not be loaded.', err.message));
  }
  card.appendChild(lineConditionBlock(line)); // fused condition of all runs first (issue 9)
  card.appendChild(sectionsTable(line, order));
  return { card, draw: () => renderStrip(strip, line, exceedances, order, (e) => {
    const s = (line.sections || []).find((x) => x.code === e.section)
      || (line.sections || []).find((x) => e.peak_m >= x.start_m && e.peak_m <= x.end_m);
    if (s) location.assign(sectionHref(line, s, e.peak_m));
  }) };
}

startPage('lines', async (user, main) => {
  const lines = await api('/api/v1/lines');
  main.replaceChildren(el('div', { class: 'page-head' }, el('h1', {}, 'Lines'),
    el('span', { class: 'muted' }, 'Latest condition of each section; colours: ok · target · maintenance · urgent')));
  const list = Array.isArray(lines) ? lines : (lines && lines.items) || [];
  if (!list.length) {
    main.appendChild(el('div', { class: 'message info' }, 'No lines defined yet. An engineer can add one through POST /api/v1/lines (see docs/api.md).'));
    return;
  }
  const cards = await Promise.all(list.map(lineCard));
  for (const c of cards) main.appendChild(c.card);
  await Promise.all(cards.map((c) => c.draw()));
});
