"""``trackscope fuse`` end to end on a few small simulated runs (logs + sidecars, the real pipeline).

Four station-to-station runs over a 2.5 km line (two up, two down, iOS and Android, 60-100 km/h,
cars +-5 %) and one bad run (a car far from its preset with a loose, knocking device).  Bounds are
measured values plus a margin (figures in the comments).

Each run is analysed with its vehicle calibration (the default), which corrects most of the bad
run's wrong car; what is left, the knocking, puts its residual at about 3x its stated uncertainty,
the exclusion limit. So the bad run is either excluded or down-weighted to a few per cent of the
weight; both are a flagged run with its reason, and either way it must not move the fused profile.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from trackscope.bench.fusion import CAR_FIELDS, RunSpec, bench_line, default_specs, simulate_run, truth_on_grid
from trackscope.cli import main
from trackscope.fusion.condition import FUSED_COLUMNS


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuse")
    line = bench_line(2500.0)
    (base / "line.json").write_text(json.dumps(line.to_dict()), encoding="utf-8")
    rng = np.random.default_rng(3)
    specs = [RunSpec(f"r{i}", d, v, c, seed=300 + i, car_scale={f: float(1 + rng.uniform(-0.05, 0.05))
                                                                  for f in CAR_FIELDS})
             for i, (d, v, c) in enumerate((("up", 60.0, "ios"), ("down", 100.0, "android"),
                                            ("up", 85.0, "android"), ("down", 75.0, "ios")))]
    bad = default_specs(1, bad=True)[-1]
    runs = [simulate_run(sp, line, base) for sp in specs + [bad]]
    out, summary = base / "fused.csv", base / "summary.json"
    code = main(["fuse", "--line", str(base / "line.json"), *[str(r["log"]) for r in runs],
                 "--out", str(out), "--summary", str(summary)])
    return {"code": code, "csv": pd.read_csv(out), "summary": json.loads(summary.read_text()), "line": line,
            "truth": runs[0]["profile"], "bad": bad.name}


def test_fuse_writes_the_spec_columns(fused):
    assert fused["code"] == 0
    df = fused["csv"]
    assert tuple(df.columns) == FUSED_COLUMNS
    d = df["distance_m"].to_numpy()
    assert d[0] == 0.0 and np.allclose(np.diff(d), 0.25) and d[-1] == 2500.0
    inner = df[(df["distance_m"] > 300) & (df["distance_m"] < 2200)]
    n_bad = 0 if fused["summary"]["n_excluded"] else 1  # an excluded bad run is counted nowhere
    assert (inner["n_runs"] == 4 + n_bad).all()
    assert inner[["vertical_sd_mm", "lateral_sd_mm", "speed_kmh"]].notna().all().all()
    assert inner["speed_kmh"].between(55, 105).all()
    empty = df[df["n_runs"].isna()]
    assert empty.drop(columns="distance_m").isna().all().all()


def test_fused_profile_matches_the_truth(fused):
    df = fused["csv"]
    tr = truth_on_grid(fused["truth"], df["distance_m"].to_numpy())
    m = (df["distance_m"] > 300) & (df["distance_m"] < 2200)
    for ch in ("vertical", "lateral"):
        est, t = df[f"{ch}_mm"].to_numpy()[m], tr[ch][m]
        cc = np.corrcoef(est, t)[0, 1]
        gain = np.polyfit(t, est, 1)[0]
        # measured (as placed: the consensus frame's chainage error is in it; runs calibrated):
        # CC 0.9886 / 0.9883, gain 0.962 / 0.957
        assert cc > 0.983, ch
        assert 0.94 < gain < 0.99, ch


def test_summary_has_weights_warps_and_the_flagged_bad_run(fused):
    s = fused["summary"]
    assert s["n_runs"] == 5 and s["rejected"] == []
    rows = {r["run_id"]: r for r in s["runs"]}
    bad = rows[fused["bad"]]
    assert any("uncertainty" in x or "gain" in x for x in bad["reasons"])
    assert [e["run_id"] for e in s["excluded"]] == ([fused["bad"]] if bad["excluded"] else [])
    assert s["n_excluded"] == len(s["excluded"])
    if not bad["excluded"]:
        # measured with the calibration: residual 2.97 / 2.88x its sigma, down-weighted x0.11 / x0.12,
        # weight share 2.8 / 2.6 % (the good runs 21-26 %)
        for ch in ("vertical", "lateral"):
            assert bad["inflation"][ch] > 5.0, ch
            assert bad["weight_share"][ch] < 0.05, ch
    for rid, r in rows.items():
        assert set(r["warp"]) >= {"offset_m", "stretch_m_per_km", "knots_m", "shift_m"}
        assert abs(r["warp"]["offset_m"]) < 3.0
        if rid != fused["bad"]:
            assert 0.1 < r["weight_share"]["vertical"] < 0.6
            assert not [c for c in r["changes_vs_others"] if c["significant"]]
    assert "weighted mean speed" in s["columns_note"]
    sec = s["sections"][0]
    assert sec["code"] == "A-B" and sec["vertical"]["mean_sd_mm"] > 0
    # each run against the others, measured (track SD 2.8 mm): the good runs 0.20-0.24 mm, the bad
    # run 0.67 mm (vertical; lateral 0.16-0.24 / 0.66); it is in the pooled figure when it is included
    for ch in ("vertical", "lateral"):
        rep = {r["run_id"]: r["rms_diff_mm"] for r in sec["repeatability"][ch]["runs"]}
        assert max(v for k, v in rep.items() if k != fused["bad"]) < 0.27, (ch, rep)
        if not bad["excluded"]:
            assert rep[fused["bad"]] > 0.5, (ch, rep)


def test_fuse_rejects_a_bad_line(tmp_path, capsys):
    (tmp_path / "line.json").write_text("{}", encoding="utf-8")
    code = main(["fuse", "--line", str(tmp_path / "line.json"), str(tmp_path / "x.csv"), "--out",
                 str(tmp_path / "o.csv")])
    assert code == 1
    assert "rejected" in capsys.readouterr().err
