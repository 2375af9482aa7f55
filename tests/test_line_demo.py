"""The committed demo line and reference load, and match what sample_runs/generate.py builds."""

import importlib.util
import json
from pathlib import Path

import numpy as np

from trackscope.track.line import load_line
from trackscope.ingest.reference import load_reference

DEMO = Path(__file__).resolve().parents[1] / "sample_runs"


def _generator():
    spec = importlib.util.spec_from_file_location("demo_generate", DEMO / "generate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_demo_line_files_agree_with_the_generator():
    line = load_line(DEMO / "DEMO_line.json")
    assert [s.code for s in line.sections()] == ["S1-S2", "S2-S3", "S3-S4", "S4-S5", "S5-S6"]
    assert line.length_m == 20_000.0
    radii = sorted(abs(c.radius_m) for c in line.curves)
    assert radii[0] == 400 and radii[-1] == 1200
    table = line.tolerance_table()
    assert table.illustrative and "ILLUSTRATIVE" in table.notes.upper()
    assert json.loads((DEMO / "DEMO_line.json").read_text()) == json.loads(json.dumps(_generator().demo_line().to_dict()))
    csv_line = load_line(DEMO / "DEMO_line.csv")
    g = np.arange(0, 20_000, 5.0)
    np.testing.assert_allclose(csv_line.curvature_at(g), line.curvature_at(g))
    np.testing.assert_allclose(csv_line.speed_limit_at(g), line.speed_limit_at(g))
    # the derived polyline (CSV: stations + curves) and the stored one agree to a few metres
    la, lo = line.position_at(g)
    lb, lob = csv_line.position_at(g)
    assert np.max(np.hypot((la - lb) * 111_000, (lo - lob) * 91_000)) < 5.0


def test_demo_reference_and_runs_are_consistent():
    line = load_line(DEMO / "DEMO_line.json")
    ref = load_reference(DEMO / "DEMO_reference.csv.gz")
    assert ref.line_code == "DEMO"
    assert ref.chainage_m[0] == 0.0 and ref.chainage_m[-1] == 20_000.0
    assert {"vertical_mm", "lateral_mm", "curvature_1pm", "cross_level_mm", "gauge_mm"} <= set(ref.channels)
    np.testing.assert_allclose(ref.channels["curvature_1pm"], line.curvature_at(ref.chainage_m), atol=1e-7)
    runs = sorted((DEMO / "runs").glob("*.json"))
    assert len(runs) >= 4
    dirs = {json.loads(p.read_text())["direction"] for p in runs}
    assert dirs == {"up", "down"}
    total = sum(p.stat().st_size for p in DEMO.rglob("*") if p.is_file())
    assert total < 20 * 1024 * 1024
