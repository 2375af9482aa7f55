// Line map: an SVG drawn from the line's own geometry (GET /api/v1/lines/{code}/geometry: alignment
// polyline, else stations joined by the design curvature, else a schematic), sections coloured by their
// latest condition, exceedances as markers linking to the section view. No tile server is needed; a
// configured tile URL (TRACKSCOPE_MAP_TILE_URL) is drawn underneath when the line has coordinates.

import { api } from './api.js';
import { el } from './dom.js';
import { chainage, length, stationNamer } from './format.js';
import { parseTolerances, color, condition, severity, COLORS, CONDITIONS } from './levels.js';
import { startPage } from './layout.js';
import { lineReportPicker, measureSetControl } from './reports.js';
import { alertsPanel } from './alerts-panel.js';

const SVG_NS = 'http://www.w3.org/2000/svg';
const R_EARTH = 6378137.0; // Web Mercator sphere, m
const enc = encodeURIComponent;

/** An SVG element; attributes set with setAttribute, text only through textContent. */
function svg(tag, attrs = {}, ...children) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined) continue;
    if (k === 'text') node.textContent = String(v);
    else if (k === 'dataset') Object.assign(node.dataset, v);
    else node.setAttribute(k, String(v));
  }
  for (const c of children.flat()) if (c) node.appendChild(c);
  return node;
}

/** Web Mercator metres of a lat/lon (the tiles' projection; conformal, so the line keeps its shape). */
export function mercator(latDeg, lonDeg) {
  const lat = Math.max(-85, Math.min(85, latDeg)) * Math.PI / 180;
  return [R_EARTH * lonDeg * Math.PI / 180, R_EARTH * Math.log(Math.tan(Math.PI / 4 + lat / 2))];
}

/** Index i with xs[i] <= x < xs[i+1] (clamped), for increasing xs. */
function bracket(xs, x) {
  let lo = 0;
  let hi = xs.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (xs[mid] <= x) lo = mid; else hi = mid;
  }
  return lo;
}

/**
 * The line's centreline in plane coordinates with chainage look-up.
 * @param {object} geo geometry response
 */
export function centreline(geo) {
  const ch = geo.chainage_m;
  const pts = geo.georeferenced
    ? ch.map((_, i) => mercator(geo.lat_deg[i], geo.lon_deg[i]))
    : ch.map((_, i) => [geo.x_m[i], geo.y_m[i]]);
  // Mercator stretches distances by 1/cos(lat): a scale bar needs ground metres per plane unit.
  const midLat = geo.georeferenced ? geo.lat_deg[Math.floor(ch.length / 2)] : 0;
  const groundPerUnit = geo.georeferenced ? Math.cos(midLat * Math.PI / 180) : 1;
  function at(c) {
    if (!ch.length) return [0, 0];
    if (c <= ch[0]) return pts[0];
    if (c >= ch[ch.length - 1]) return pts[pts.length - 1];
    const i = bracket(ch, c);
    const f = (c - ch[i]) / ((ch[i + 1] - ch[i]) || 1);
    return [pts[i][0] + f * (pts[i + 1][0] - pts[i][0]), pts[i][1] + f * (pts[i + 1][1] - pts[i][1])];
  }
  function stretch(a, b) {
    const out = [at(a)];
    for (let i = 0; i < ch.length; i += 1) if (ch[i] > a && ch[i] < b) out.push(pts[i]);
    out.push(at(b));
    return out;
  }
  const xs = pts.map((p) => p[0]);
  const ys = pts.map((p) => p[1]);
  const bbox = [Math.min(...xs), Math.min(...ys), Math.max(...xs), Math.max(...ys)];
  return { pts, at, stretch, bbox, groundPerUnit };
}

function niceLength(m) {
  const p = 10 ** Math.floor(Math.log10(m));
  for (const k of [5, 2, 1]) if (k * p <= m) return k * p;
  return p;
}

/** Tile URL of a template ({z}/{x}/{y}, optional {s}). */
function tileHref(template, z, x, y) {
  return template.replace('{z}', z).replace('{x}', x).replace('{y}', y).replace('{s}', 'a');
}

class LineMap {
  /**
   * @param {HTMLElement} host
   * @param {object} geo geometry response
   * @param {object} line line detail (sections with latest condition)
   * @param {Array} exceedances the latest results' exceedances
   * @param {string[]} order the line's level order
   */
  constructor(host, geo, line, exceedances, order) {
    this.host = host;
    this.geo = geo;
    this.line = line;
    this.exc = [...exceedances].sort((a, b) => severity(a.level, order) - severity(b.level, order));
    this.order = order;
    this.cl = centreline(geo);
    this.tiles = !!(geo.tile_url && geo.georeferenced);
    this.name = stationNamer(line.stations);
    this.root = svg('svg', { id: 'map-svg', class: 'line-map', role: 'img',
      'aria-label': `map of line ${line.code}`, xmlns: SVG_NS });
    host.appendChild(this.root);
    this.reset();
    this.bind();
  }

  size() {
    const r = this.host.getBoundingClientRect();
    return [Math.max(200, r.width || 800), Math.max(200, r.height || 520)];
  }

  reset() {
    const [w, h] = this.size();
    const [x0, y0, x1, y1] = this.cl.bbox;
    this.cx = (x0 + x1) / 2;
    this.cy = (y0 + y1) / 2;
    this.scale = Math.min((w - 80) / Math.max(x1 - x0, 1), (h - 80) / Math.max(y1 - y0, 1));
    this.draw();
  }

  toScreen([x, y]) {
    const [w, h] = this.size();
    return [(x - this.cx) * this.scale + w / 2, h / 2 - (y - this.cy) * this.scale];
  }

  zoom(factor, sx, sy) {
    const [w, h] = this.size();
    const px = sx ?? w / 2;
    const py = sy ?? h / 2;
    // keep the plane point under the pointer where it is
    const wx = this.cx + (px - w / 2) / this.scale;
    const wy = this.cy - (py - h / 2) / this.scale;
    this.scale *= factor;
    this.cx = wx - (px - w / 2) / this.scale;
    this.cy = wy + (py - h / 2) / this.scale;
    this.draw();
  }

  bind() {
    this.root.addEventListener('wheel', (ev) => {
      ev.preventDefault();
      const r = this.root.getBoundingClientRect();
      this.zoom(ev.deltaY < 0 ? 1.25 : 0.8, ev.clientX - r.left, ev.clientY - r.top);
    }, { passive: false });
    let drag = null;
    this.root.addEventListener('pointerdown', (ev) => {
      drag = { x: ev.clientX, y: ev.clientY, cx: this.cx, cy: this.cy, moved: false };
    });
    this.root.addEventListener('pointermove', (ev) => {
      if (!drag) return;
      const dx = ev.clientX - drag.x;
      const dy = ev.clientY - drag.y;
      if (!drag.moved && Math.hypot(dx, dy) < 4) return; // a click, not a pan
      drag.moved = true;
      this.cx = drag.cx - dx / this.scale;
      this.cy = drag.cy + dy / this.scale;
      this.draw();
    });
    const end = () => { this.dragged = drag && drag.moved; drag = null; };
    this.root.addEventListener('pointerup', end);
    this.root.addEventListener('pointerleave', end);
    // a pan that ends over a marker must not follow its link
    this.root.addEventListener('click', (ev) => { if (this.dragged) { ev.preventDefault(); this.dragged = false; } }, true);
    window.addEventListener('resize', () => this.draw());
  }

  drawTiles(g) {
    const [w, h] = this.size();
    const world = 2 * Math.PI * R_EARTH;
    const z = Math.max(0, Math.min(19, Math.round(Math.log2((this.scale * world) / 256))));
    const n = 2 ** z;
    const tileM = world / n;
    const left = this.cx - w / 2 / this.scale;
    const right = this.cx + w / 2 / this.scale;
    const top = this.cy + h / 2 / this.scale;
    const bottom = this.cy - h / 2 / this.scale;
    const tx0 = Math.floor((left + world / 2) / tileM);
    const tx1 = Math.floor((right + world / 2) / tileM);
    const ty0 = Math.floor((world / 2 - top) / tileM);
    const ty1 = Math.floor((world / 2 - bottom) / tileM);
    if ((tx1 - tx0 + 1) * (ty1 - ty0 + 1) > 200) return;
    for (let tx = tx0; tx <= tx1; tx += 1) {
      for (let ty = Math.max(0, ty0); ty <= Math.min(n - 1, ty1); ty += 1) {
        const [sx, sy] = this.toScreen([tx * tileM - world / 2, world / 2 - ty * tileM]);
        const img = svg('image', { x: sx.toFixed(1), y: sy.toFixed(1), width: (tileM * this.scale + 0.5).toFixed(1),
          height: (tileM * this.scale + 0.5).toFixed(1), preserveAspectRatio: 'none', class: 'map-tile',
          dataset: { z, x: ((tx % n) + n) % n, y: ty } });
        img.setAttribute('href', tileHref(this.geo.tile_url, z, ((tx % n) + n) % n, ty));
        img.addEventListener('error', () => img.remove()); // an unreachable tile server leaves the vector map
        g.appendChild(img);
      }
    }
  }

  draw() {
    const [w, h] = this.size();
    this.root.setAttribute('viewBox', `0 0 ${w} ${h}`);
    this.root.setAttribute('width', w);
    this.root.setAttribute('height', h);
    const tiles = svg('g', { id: 'map-tiles' });
    if (this.tiles && this.showTiles !== false) this.drawTiles(tiles);
    const path = (pts) => pts.map((p) => this.toScreen(p).map((v) => v.toFixed(1)).join(',')).join(' ');
    const sections = svg('g', { id: 'map-sections' });
    for (const s of this.line.sections || []) {
      const pts = path(this.cl.stretch(s.start_m, s.end_m));
      const level = s.latest ? s.latest.worst_level : null;
      const cond = s.latest ? condition(level, this.order) : 'none';
      const href = `/lines/${enc(this.line.code)}/sections/${enc(s.code)}`;
      const title = `${this.name(s.from_station)} → ${this.name(s.to_station)} (${s.code}) ${chainage(s.start_m)} – ${chainage(s.end_m)}: `
        + (s.latest ? `worst level ${level || 'ok'}` : 'no analysed run');
      sections.appendChild(svg('a', { href, class: 'map-section-link' },
        svg('polyline', { points: pts, class: 'map-casing' }),
        svg('polyline', { points: pts, class: `map-section cond-${cond}`, stroke: s.latest ? COLORS[cond] : COLORS.none,
          dataset: { section: s.code, condition: cond } }, svg('title', { text: title }))));
    }
    const stations = svg('g', { id: 'map-stations' });
    for (const st of this.geo.stations) {
      const [x, y] = this.toScreen(this.cl.at(st.chainage_m));
      stations.appendChild(svg('g', { class: 'map-station', dataset: { station: st.code } },
        svg('circle', { cx: x.toFixed(1), cy: y.toFixed(1), r: 5 }),
        svg('text', { x: (x + 8).toFixed(1), y: (y - 8).toFixed(1), text: st.name || st.code }),
        svg('title', { text: `${st.name || st.code} (${st.code}) ${chainage(st.chainage_m)}` })));
    }
    const markers = svg('g', { id: 'map-exceedances' });
    for (const e of this.exc) {
      const sec = (this.line.sections || []).find((s) => s.code === e.section)
        || (this.line.sections || []).find((s) => e.peak_m >= s.start_m && e.peak_m <= s.end_m);
      if (!sec) continue;
      const [x, y] = this.toScreen(this.cl.at(e.peak_m));
      const href = `/lines/${enc(this.line.code)}/sections/${enc(sec.code)}#at=${e.peak_m.toFixed(1)}`;
      const size = 7 + 1.5 * severity(e.level, this.order);
      const d = `M${(x - size).toFixed(1)},${(y - 2 * size).toFixed(1)} L${(x + size).toFixed(1)},${(y - 2 * size).toFixed(1)} L${x.toFixed(1)},${y.toFixed(1)} Z`;
      markers.appendChild(svg('a', { href, class: 'map-marker', dataset: { peak: e.peak_m, level: e.level, section: sec.code } },
        svg('path', { d, fill: color(e.level, this.order) }),
        svg('title', { text: `${e.level}: ${e.channel} ${e.kind} ${Number(e.peak_mm).toFixed(1)} mm at ${chainage(e.peak_m)} (${sec.code}) — open the section` })));
    }
    // scale bar (ground metres) and, with coordinates, north
    const groundPerPx = this.cl.groundPerUnit / this.scale;
    const barM = niceLength(groundPerPx * 120);
    const barPx = barM / groundPerPx;
    const deco = svg('g', { id: 'map-scale', class: 'map-deco' },
      svg('line', { x1: 16, y1: h - 18, x2: (16 + barPx).toFixed(1), y2: h - 18 }),
      svg('text', { x: 16, y: h - 24, text: length(barM) }));
    if (this.geo.georeferenced) {
      deco.appendChild(svg('g', { class: 'map-north' }, svg('path', { d: `M${w - 24},14 l7,18 l-7,-5 l-7,5 Z` }),
        svg('text', { x: w - 28, y: 46, text: 'N' })));
    }
    this.root.replaceChildren(tiles, sections, stations, markers, deco);
  }
}

function legend(geo) {
  const note = geo.source === 'alignment' ? 'drawn from the line\'s alignment polyline'
    : geo.source === 'stations' ? 'drawn from the stations\' positions and the design curves'
      : 'schematic: the line has no coordinates; drawn from its curves (start heading east)';
  return el('div', { class: 'legend-inline', id: 'map-legend' },
    CONDITIONS.map((c) => el('span', {}, el('span', { class: 'swatch', style: { background: COLORS[c] } }), c)),
    el('span', {}, el('span', { class: 'swatch', style: { background: COLORS.none } }), 'no data'),
    el('span', {}, '▼ exceedance of the newest run per section (click: section view)'),
    el('span', { id: 'map-source' }, note),
    geo.tile_url && geo.georeferenced ? el('span', {}, `tiles: ${geo.tile_attribution || 'configured tile server'}`) : null);
}

startPage('lines', async (user, main) => {
  const m = location.pathname.match(/^\/lines\/([^/]+)\/map\/?$/);
  if (!m) throw new Error(`not a map address: ${location.pathname}`);
  const code = decodeURIComponent(m[1]);
  const base = `/api/v1/lines/${enc(code)}`;
  const [geo, line, exc] = await Promise.all([api(`${base}/geometry`), api(base), api(`${base}/exceedances`)]);
  const order = parseTolerances(line.tolerances).order;
  document.title = `Map · ${code} · TrackScope`;
  const host = el('div', { class: 'map-host', id: 'map-host' });
  const controls = el('div', { class: 'actions map-controls' });
  main.replaceChildren(
    el('div', { class: 'page-head' },
      el('div', {},
        el('div', { class: 'muted' }, el('a', { href: '/' }, 'Lines'), ' / ', code),
        el('h1', { id: 'map-title' }, `${code}${line.name ? ` · ${line.name}` : ''}`),
        el('div', { class: 'muted' }, `${length(line.length_m)} · ${(line.sections || []).length} sections`)),
      el('div', { class: 'actions' }, measureSetControl(code, user))),
    el('section', { class: 'panel' }, el('div', { class: 'panel-head' }, el('h2', {}, 'Map'), controls), host, legend(geo)),
    el('section', { class: 'panel', id: 'line-report' }, lineReportPicker(code)),
    alertsPanel(code, user, order));
  const map = new LineMap(host, geo, line, Array.isArray(exc) ? exc : [], order);
  const button = (id, text, fn) => { const b = el('button', { type: 'button', id }, text); b.addEventListener('click', fn); return b; };
  controls.append(button('map-zoom-in', '+', () => map.zoom(1.5)), button('map-zoom-out', '−', () => map.zoom(1 / 1.5)),
    button('map-reset', 'Whole line', () => map.reset()));
  if (map.tiles) {
    controls.append(button('map-tiles-toggle', 'Tiles on/off', () => { map.showTiles = map.showTiles === false; map.draw(); }));
  }
  if (!geo.georeferenced) main.insertBefore(el('div', { class: 'message info' }, 'This line has no coordinates: the map is a schematic from its design curves.'), main.children[1]);
  if (!exc || !exc.length) host.after(el('p', { class: 'muted', id: 'map-no-exceedances' }, 'No exceedances in the newest results.'));
});
