// Lines overview: every line with its sections (station to station), the latest condition of each
// section, and a chainage strip of the whole line with the exceedances of the latest results.

import { api } from './api.js';
import { el, table, emptyRow } from './dom.js';
import { chartFigure, loadPlotly } from './charts.js';
import { chainage, length, num, stationNamer } from './format.js';
import { chip, parseTolerances, COLORS, CONDITIONS } from './levels.js';
import { startPage } from './layout.js';
import { infoBox, warnBox } from './notices.js';
import { renderStrip } from './plots.js';
import { itemTimeEl } from './times.js';
import { reportLinks } from './reports.js';
import { lineConditionBlock } from './condition.js';

function sectionHref(line, section, atM) {
  const base = `/lines/${encodeURIComponent(line.code)}/sections/${encodeURIComponent(section.code)}`;
  return atM === undefined ? base : `${base}#at=${atM.toFixed(1)}`;
}

function legend(checked) {
  if (!checked) {
    return el('div', { class: 'legend-inline strip-legend' },
      el('span', {}, 'Bar: sections'),
      el('span', {}, el('span', { class: 'swatch', style: { background: COLORS.unchecked } }), 'analysed, not checked (no tolerance table)'),
      el('span', {}, el('span', { class: 'swatch', style: { background: COLORS.none, opacity: 0.5 } }), 'no data'));
  }
  return el('div', { class: 'legend-inline strip-legend' },
    el('span', {}, 'Bar: each section coloured by the worst level of its newest run:'),
    CONDITIONS.map((c) => el('span', {}, el('span', { class: 'swatch', style: { background: COLORS[c] } }), c === 'ok' ? 'ok (within all levels)' : c)),
    el('span', {}, el('span', { class: 'swatch', style: { background: COLORS.none, opacity: 0.5 } }), 'no data'),
    el('span', {}, '▼ exceedance (click to open the section there)'));
}

function sectionsTable(line, order, checked) {
  const name = stationNamer(line.stations);
  const cols = [
    { label: 'Section' }, { label: 'Chainage (km+m)', num: true }, { label: 'Length', num: true }, { label: 'Condition' },
    { label: 'Largest 200 m SD V / L (mm)', num: true, title: 'largest 200 m standard deviation, vertical / lateral' },
    { label: 'FRA class V / L', num: true }, { label: 'Largest |versine| V / L (mm)', num: true, title: '10 m chord versine' },
    { label: 'Exceedances', num: true }, { label: 'Newest run (recorded)' },
  ];
  const t = table(cols, `sections-${line.code}`);
  if (!(line.sections || []).length) t.tbody.appendChild(emptyRow(cols.length, 'This line has no sections: its definition names fewer than two stations.'));
  for (const s of line.sections || []) {
    const L = s.latest;
    const fra = (L && L.fra_class) || {};
    const mv = (L && L.max_abs_versine_mm) || {};
    t.tbody.appendChild(el('tr', { dataset: { section: s.code } },
      el('td', {}, el('a', { href: sectionHref(line, s), class: 'nowrap' }, `${name(s.from_station)} → ${name(s.to_station)}`),
        el('div', { class: 'muted mono' }, s.code)),
      el('td', { class: 'num' }, `${chainage(s.start_m)} – ${chainage(s.end_m)}`),
      el('td', { class: 'num' }, length(s.end_m - s.start_m)),
      el('td', {}, !L ? chip(null, { noData: true }) : checked || L.n_exceedances ? chip(L.worst_level, { order })
        : el('span', { class: 'chip', title: 'the line has no tolerance table' }, 'not checked')),
      el('td', { class: 'num' }, L ? `${num(L.sd_max_vertical_mm, 2)} / ${num(L.sd_max_lateral_mm, 2)}` : '–'),
      el('td', { class: 'num' }, L ? `${fra.vertical ?? '–'} / ${fra.lateral ?? '–'}` : '–'),
      el('td', { class: 'num' }, L ? `${num(mv.vertical, 1)} / ${num(mv.lateral, 1)}` : '–'),
      el('td', { class: 'num' }, !L ? '–' : checked || L.n_exceedances ? String(L.n_exceedances ?? '–') : 'not checked'),
      el('td', {}, L ? el('a', { href: `/runs/${encodeURIComponent(L.run_id)}` }, `#${L.run_id} `,
        itemTimeEl(L)) : el('span', { class: 'muted' }, 'none yet'))));
  }
  return t.wrap;
}

async function lineCard(line) {
  const strip = chartFigure({ id: `strip-${line.code}`, cls: 'plot plot-strip', label: `chainage strip of line ${line.code}` });
  const card = el('section', { class: 'panel line-card', dataset: { line: line.code } },
    el('div', { class: 'panel-head' },
      el('h2', {}, line.name ? `${line.code} · ${line.name}` : line.code),
      el('span', { class: 'muted' }, `${length(line.length_m)} · ${(line.sections || []).length} section${(line.sections || []).length === 1 ? '' : 's'}`),
      el('div', { class: 'actions' }, el('a', { class: 'button', href: `/runs?line=${encodeURIComponent(line.code)}` }, 'Runs on this line'),
        el('a', { class: 'button', id: `map-link-${line.code}`, href: `/lines/${encodeURIComponent(line.code)}/map` }, 'Map'),
        reportLinks({ line: line.code }, `line-report-${line.code}`))),
    strip.figure);
  let tol = parseTolerances(null);
  let exceedances = [];
  let detailOk = false;
  try {
    const [detail, exc] = await Promise.all([
      api(`/api/v1/lines/${encodeURIComponent(line.code)}`),
      api(`/api/v1/lines/${encodeURIComponent(line.code)}/exceedances`),
    ]);
    tol = parseTolerances(detail && detail.tolerances);
    detailOk = true;
    exceedances = Array.isArray(exc) ? exc : (exc && exc.items) || [];
  } catch (err) {
    card.appendChild(warnBox(`The tolerance levels and exceedances of line ${line.code} could not be loaded.`, err.message,
      'The sections are listed without them; reload the page to try again.'));
  }
  // Without the line's details the levels are unknown: show the conditions as the API gave them.
  const checked = !detailOk || tol.flat.length > 0;
  if (detailOk && !checked) {
    card.appendChild(infoBox('No tolerance table for this line: sections are not checked against levels.', null,
      'An engineer can add a table to the line definition (docs/lines-references-curves.md).'));
  }
  card.insertBefore(legend(checked), strip.figure.nextSibling);
  card.insertBefore(el('div', { class: 'spacer-8' }), strip.figure.nextSibling.nextSibling);
  card.appendChild(lineConditionBlock(line)); // fused condition of all runs first (issue 9)
  card.appendChild(sectionsTable(line, tol.order, checked));
  return { card, draw: () => renderStrip(strip.plot, line, exceedances, tol.order, (e) => {
    const s = (line.sections || []).find((x) => x.code === e.section)
      || (line.sections || []).find((x) => e.peak_m >= x.start_m && e.peak_m <= x.end_m);
    if (s) location.assign(sectionHref(line, s, e.peak_m));
  }, { checked }) };
}

startPage('lines', async (user, main) => {
  const plotly = loadPlotly();
  plotly.catch(() => {});
  const lines = await api('/api/v1/lines');
  main.replaceChildren(el('div', { class: 'page-head' }, el('h1', {}, 'Lines'),
    el('span', { class: 'muted' }, 'Latest condition of each section from its newest analysed run')));
  const list = Array.isArray(lines) ? lines : (lines && lines.items) || [];
  if (!list.length) {
    main.appendChild(infoBox('No lines defined yet.', null, 'An engineer can add one through POST /api/v1/lines (see docs/api.md); runs uploaded with that line code are then placed on it.'));
    return;
  }
  const cards = await Promise.all(list.map(lineCard));
  for (const c of cards) main.appendChild(c.card);
  await Promise.all(cards.map((c) => c.draw()));
});
