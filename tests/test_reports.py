"""Exception reports: read the PDF and the CSV back (text, pages, rows), from plain data and from a
simulated run analysed on its line."""

from __future__ import annotations

import csv
import io
import json
import numpy as np
import pytest
from pypdf import PdfReader

from trackscope.bench.report import synthetic_condition
from trackscope.cli import main as cli_main
from trackscope.track.line import Line, Station
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import analyze_run
from trackscope.reports import (
    ReportData,
    ReportError,
    format_km,
    render_csv,
    render_pdf,
    report_from_analysis,
    report_from_profile,
)
from trackscope.simulate.defects import Defect
from trackscope.simulate.line_run import simulate_line_run
from trackscope.track.tolerances import ILLUSTRATIVE


def _pdf_text(pdf: bytes) -> tuple[int, str]:
    reader = PdfReader(io.BytesIO(pdf))
    return len(reader.pages), "\n".join(p.extract_text() for p in reader.pages)


def _csv_rows(text: str) -> list[dict]:
    return list(csv.DictReader(line for line in text.splitlines() if not line.startswith("#")))


def test_format_km():
    assert format_km(12345.4) == "12+345"
    assert format_km(999.6) == "1+000"
    assert format_km(-120.0) == "-0+120"
    assert format_km(float("nan")) == ""


@pytest.fixture(scope="module")
def condition():
    line, profile = synthetic_condition(length_km=3.0, n_exceptions=6, seed=2)
    return line, profile, report_from_profile(profile, line=line, period="2026-09-01 .. 2026-12-01",
                                              source_note="synthetic condition")


def test_line_report_pdf_lists_every_exception_with_location(condition):
    line, _profile, data = condition
    assert len(data.exceptions) >= 6
    pdf = render_pdf(data, km_per_page=1.0)
    pages, text = _pdf_text(pdf)
    # header + exception list on the first page, then one plot page per km of 0..3 km
    assert pages == 1 + 3
    assert "ILLUSTRATIVE" in text and "UNCONFIRMED" in text
    assert "demo-illustrative-10m-versine" in text and "2026-09-01 .. 2026-12-01" in text
    for e in data.exceptions:
        assert e.location in text
    assert text.count("Continuous distance plot") == 3
    assert "vertical 10 m versine" in text
    # lat/lon of the first exception is the centreline position at its chainage
    e0 = data.exceptions[0]
    lat, lon = line.position_at(np.array([e0.peak_m]))
    assert e0.lat_deg == pytest.approx(float(lat[0]), abs=1e-9) and f"{e0.lat_deg:.6f}" in text
    assert e0.nearest_station.startswith("S")


def test_csv_has_one_row_per_exception_and_survives_a_json_round_trip(condition):
    _line, _profile, data = condition
    text = render_csv(data)
    rows = _csv_rows(text)
    assert len(rows) == len(data.exceptions)
    assert "# illustrative: true" in text
    assert [r["location_kmm"] for r in rows] == [e.location for e in data.exceptions]
    assert {r["measure"] for r in rows} == {"versine_10m"}
    assert all(abs(float(r["peak_value"])) > float(r["threshold"]) for r in rows)
    again = ReportData.from_dict(json.loads(json.dumps(data.to_dict())))
    assert render_csv(again) == text
    assert _pdf_text(render_pdf(again))[0] == _pdf_text(render_pdf(data))[0]


def test_bad_report_input_is_refused():
    for bad in ({}, {"format": "other"}, {"format": "trackscope-report-v1", "channels": [{"column": "x"}]},
                {"format": "trackscope-report-v1", "channels": [{"column": "x", "distance_m": [0, 1], "values": [1]}]}):
        with pytest.raises(ReportError):
            ReportData.from_dict(bad)
    with pytest.raises(ValueError):
        render_pdf(ReportData(kind="run", title="t"), km_per_page=0)


def test_report_without_exceptions_says_so():
    line, profile = synthetic_condition(length_km=1.0, n_exceptions=0, seed=3)
    data = report_from_profile(profile, line=line)
    pages, text = _pdf_text(render_pdf(data))
    assert data.exceptions == [] and "No exceedance" in text and pages == 2


# ------------------------------------------------------------------ from a simulated, analysed run
DIP_AT_M = 1200.0


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report_run")
    line = Line(code="RPT", name="Report test line",
                stations=[Station("A", "Alpha", 0.0, 35.0, 135.0), Station("B", "Bravo", 1000.0, 35.006, 135.0075),
                          Station("C", "Charlie", 2200.0, 35.0135, 135.0165)],
                tolerances=ILLUSTRATIVE["demo-illustrative-10m-versine"].to_dict(), max_speed_kmh=80.0)
    log = tmp / "run.csv.gz"
    simulate_line_run(log, line, stops=False, seed=5, fra_class=6,
                      defects=[Defect("dip", DIP_AT_M - 4.0, DIP_AT_M + 4.0, amplitude_mm=-14.0)],
                      metadata={"started_at": "2026-12-01T09:00:00+09:00"})
    meta = read_sidecar(log)
    result = analyze_run(log, meta, line=line)
    return line, log, meta, result


def test_run_report_places_the_dip_and_carries_ride_quality(analysed):
    line, _log, meta, result = analysed
    assert result.referenced
    assert {"ride_vertical_mps2", "ride_lateral_mps2", "vertical_versine_mm"} <= set(result.channels.columns)
    ride = result.channels["ride_vertical_mps2"].to_numpy()
    assert np.isfinite(ride).mean() > 0.8
    # the dip shakes the car body: the largest vertical ride acceleration is near it
    x = result.channels["distance_m"].to_numpy()
    inner = (x > 100) & (x < 2100)
    assert abs(x[inner][np.nanargmax(np.abs(ride[inner]))] - DIP_AT_M) < 25.0
    data = report_from_analysis(result, line=line, metadata=meta, run_id=7)
    dips = [e for e in data.exceptions if e.channel == "vertical" and e.measure == "versine_10m"]
    assert dips and min(abs(e.peak_m - DIP_AT_M) for e in dips) < 3.0
    dip = min(dips, key=lambda e: abs(e.peak_m - DIP_AT_M))
    assert dip.peak_value < 0 and dip.section == "B-C" and dip.nearest_station.startswith("B Bravo (+20")
    assert dip.speed_kmh == pytest.approx(float(np.interp(dip.peak_m, result.profile["distance_m"],
                                                          result.profile["speed_kmh"])), abs=0.5)
    pages, text = _pdf_text(render_pdf(data))
    assert "run 7" in text and "2026-12-01T09:00:00+09:00" in text and format_km(dip.peak_m) in text
    assert "ride vertical 0.4-10 Hz" in text
    assert pages == 1 + 2  # the run covers -0.001..2.2 km: plot pages -0.1..1.9 and 1.9..3.9 km


def test_measure_set_of_the_line_changes_the_report(analysed):
    line, log, meta, _ = analysed
    en_line = Line.from_dict({**line.to_dict(), "measures": {"set": "en13848"}})
    result = analyze_run(log, meta, line=en_line)
    assert {"vertical_d1_mm", "vertical_d2_mm", "lateral_d1_mm", "lateral_d2_mm"} <= set(result.channels.columns)
    assert result.measures["measure_set"] == "en13848" and result.measures["sd_200m"]
    # the line's table is a 10 m versine table: its rows are not EN 13848 rows, so none is used
    assert result.exceedances == [] and any("versine_10m" in n for n in result.measures["notes"])
    data = report_from_analysis(result, line=en_line, metadata=meta)
    _pages, text = _pdf_text(render_pdf(data))
    assert "longitudinal level D1" in text and "reduced confidence" in text


def test_cli_report_render_and_line(tmp_path, condition, capsys):
    line, profile, data = condition
    (tmp_path / "data.json").write_text(json.dumps(data.to_dict()), encoding="utf-8")
    assert cli_main(["report", "render", str(tmp_path / "data.json"), "--pdf", str(tmp_path / "a.pdf"),
                     "--csv", str(tmp_path / "a.csv")]) == 0
    assert _pdf_text((tmp_path / "a.pdf").read_bytes())[0] >= 3
    (tmp_path / "line.json").write_text(json.dumps(line.to_dict()), encoding="utf-8")
    profile.to_csv(tmp_path / "cond.csv", index=False)
    assert cli_main(["report", "line", str(tmp_path / "cond.csv"), "--line", str(tmp_path / "line.json"),
                     "--csv", str(tmp_path / "b.csv")]) == 0
    assert len(_csv_rows((tmp_path / "b.csv").read_text())) == len(data.exceptions)
    (tmp_path / "bad.csv").write_text("distance_m,vertical_mm\n0,1\n", encoding="utf-8")
    assert cli_main(["report", "line", str(tmp_path / "bad.csv"), "--line", str(tmp_path / "line.json"),
                     "--csv", str(tmp_path / "c.csv")]) == 2
    assert "missing columns" in capsys.readouterr().err
