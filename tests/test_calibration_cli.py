"""``trackscope calibrate`` and ``trackscope analyze --calibration / --no-calibrate`` (issue 14)."""

from __future__ import annotations

import json

import pytest

from trackscope.cli import main
from trackscope.estimation import calibration as cal
from trackscope.estimation.params import load_vehicle
from trackscope.simulate.run import simulate_run


@pytest.fixture(scope="module")
def worn_logs(tmp_path_factory):
    v = load_vehicle("narrow-gauge-local")
    for ch in ("vertical", "lateral"):
        v = cal.apply_multipliers(v, {"k_s": 0.8, "c_s": 0.5, "c_p": 0.6}, ch)
    d = tmp_path_factory.mktemp("cli")
    logs = []
    for seed in (41, 42):
        r = simulate_run(d / f"worn{seed}.csv", vehicle=v.to_dict(), length_m=2500.0, speed_kmh=90.0, seed=seed,
                         metadata={"vehicle": "narrow-gauge-local"})
        logs.append(r["log"])
    return logs


def test_calibrate_pools_the_logs_and_the_file_serves_analyze(worn_logs, tmp_path, capsys):
    out = tmp_path / "cal.json"
    assert main(["calibrate", *map(str, worn_logs), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "used for: vertical, lateral" in text and "consistent" in text
    record = json.loads(out.read_text())
    assert record["kind"] == "trackscope-calibration" and record["calibration"]["n_runs"] == 2
    assert set(record["priors"]) == {"vertical", "lateral"}
    cs = {p["key"]: p for p in record["calibration"]["channels"]["vertical"]["parameters"]}["c_s"]
    assert 0.4 < cs["multiplier"] < 0.6  # worn secondary dampers (x0.5); measured 0.446 +- 0.044
    assert record["contradicting_runs"] == []
    # the file as the prior of an analysis
    prof = tmp_path / "p.csv"
    assert main(["analyze", str(worn_logs[0]), "--calibration", str(out), "--out", str(prof),
                 "--summary", str(tmp_path / "s.json")]) == 0
    summary = json.loads((tmp_path / "s.json").read_text())["summary"]
    assert summary["calibration"]["mode"] == "prior"
    assert main(["analyze", str(worn_logs[0]), "--no-calibrate", "--out", str(prof),
                 "--summary", str(tmp_path / "s2.json")]) == 0
    assert json.loads((tmp_path / "s2.json").read_text())["summary"]["calibration"]["mode"] == "off"


def test_calibrate_and_analyze_refuse_bad_input(worn_logs, tmp_path, capsys):
    assert main(["calibrate", str(worn_logs[0]), "--reference", str(tmp_path / "ref.csv")]) == 2
    assert main(["calibrate", str(tmp_path / "missing.csv")]) == 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"priors": {"vertical": {"keys": ["k_x"], "mean": [0.0], "cov": [[1.0]]}}}))
    assert main(["analyze", str(worn_logs[0]), "--calibration", str(bad), "--out", str(tmp_path / "p.csv")]) == 1
    assert "unknown vertical parameters" in capsys.readouterr().err
    bad.write_text("{not json")
    assert main(["analyze", str(worn_logs[0]), "--calibration", str(bad), "--out", str(tmp_path / "p.csv")]) == 1
