"""The third-party browser files in frontend/vendor/ are the published ones their manifest names, served as
recorded, and the dashboard asks for no plotly trace type that the served bundle lacks.

The manifest (frontend/vendor/vendor.json) records each file's npm package, version, the tarball's
integrity hash, the file's sha256 and its licence; scripts/fetch_vendor.py fetches a file again from its
package and checks both hashes. Whether every chart is really drawn by the bundle is checked in the
browser (tests/browser/test_charts_bundle.py); this file needs no browser.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VENDOR = REPO / "frontend" / "vendor"
JS_DIR = REPO / "frontend" / "js"
MANIFEST = json.loads((VENDOR / "vendor.json").read_text(encoding="utf-8"))["files"]
PLOTLY = next(name for name in MANIFEST if name.startswith("plotly"))

# A trace type in a trace object literal: "type: 'scattergl'". Layout and shape types (date, log, rect,
# line, data, button, ...) are told apart by this list of plotly's trace types.
PLOTLY_TRACE_TYPES = {
    "bar", "barpolar", "box", "candlestick", "carpet", "choropleth", "choroplethmap", "choroplethmapbox", "cone",
    "contour", "contourcarpet", "densitymap", "densitymapbox", "funnel", "funnelarea", "heatmap", "histogram",
    "histogram2d", "histogram2dcontour", "icicle", "image", "indicator", "isosurface", "mesh3d", "ohlc",
    "parcats", "parcoords", "pie", "quiver", "sankey", "scatter", "scatter3d", "scattercarpet", "scattergeo",
    "scattergl", "scattermap", "scattermapbox", "scatterpolar", "scatterpolargl", "scattersmith",
    "scatterternary", "splom", "streamtube", "sunburst", "surface", "table", "treemap", "violin", "volume",
    "waterfall",
}
_TYPE = re.compile(r"""\btype\s*:\s*['"]([A-Za-z0-9]+)['"]""")


def test_vendor_files_match_their_recorded_sha256_and_licence():
    assert MANIFEST, "vendor.json lists no file"
    for name, spec in MANIFEST.items():
        data = (VENDOR / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == spec["sha256"], f"{name} is not the recorded file"
        assert spec["package"] and re.fullmatch(r"\d+\.\d+\.\d+", spec["version"]), spec
        assert spec["integrity"].startswith("sha512-")
        assert spec["license"] == "MIT" and (VENDOR / spec["license_file"]).is_file()
        assert spec["version"] in name  # the name changes with the version (the browser caches it a day)


def test_plotly_bundle_is_the_recorded_partial_bundle_of_the_same_plotly_js_version():
    spec = MANIFEST[PLOTLY]
    head = (VENDOR / PLOTLY).read_bytes()[:200].decode()
    assert f"plotly.js (basic - minified) v{spec['version']}" in head
    assert spec["package"] == "plotly.js-basic-dist-min"


def test_pages_load_the_vendored_bundle():
    charts = (JS_DIR / "charts.js").read_text(encoding="utf-8")
    assert f"'/static/vendor/{PLOTLY}'" in charts
    for page in (REPO / "frontend").glob("*.html"):
        for href in re.findall(r'href="(/static/vendor/[^"]+)"', page.read_text(encoding="utf-8")):
            assert href == f"/static/vendor/{PLOTLY}", (page.name, href)
    assert not any("plotly.min.js" in p.read_text(encoding="utf-8") for p in [*JS_DIR.glob("*.js"), *(REPO / "frontend").glob("*.html")])


def test_frontend_asks_for_no_trace_type_the_bundle_lacks():
    """A trace of a type the bundle does not register is silently not drawn: find one in the sources."""
    have = set(MANIFEST[PLOTLY]["trace_types"])
    used = {}
    for path in JS_DIR.glob("*.js"):
        for t in _TYPE.findall(path.read_text(encoding="utf-8")):
            if t in PLOTLY_TRACE_TYPES:
                used.setdefault(t, set()).add(path.name)
    assert "scatter" in used  # the pattern still finds the charts' traces
    missing = {t: sorted(files) for t, files in used.items() if t not in have}
    assert not missing, f"trace types not in {PLOTLY} ({sorted(have)}): {missing}"


def test_served_bundle_is_the_recorded_file_with_cache_headers(client):
    r = client.get(f"/static/vendor/{PLOTLY}")
    assert r.status_code == 200
    assert hashlib.sha256(r.content).hexdigest() == MANIFEST[PLOTLY]["sha256"]
    assert r.headers["content-type"].startswith("application/javascript")
    assert r.headers["cache-control"] == "public, max-age=86400"
    for name in ("vendor.json", "LICENSE-plotly.js.txt", "plotly.min.js", "nope.js"):
        assert client.get(f"/static/vendor/{name}").status_code == 404, name
