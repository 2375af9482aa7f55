"""Recording-car reference import: signs, curve component, band-limited restoration, scores."""

import numpy as np
import pandas as pd
import pytest

from trackscope.track.line import Curve, Line, Station
from trackscope.ingest.reference import ReferenceError, load_reference, score_against_reference
from trackscope.simulate.defects import Defect
from trackscope.simulate.line_run import recording_car_reference, true_track
from trackscope.track.filters import bandpass_distance
from trackscope.track.stats import cc, rmse


@pytest.fixture(scope="module")
def line():
    return Line("R", "Ref test", [Station("A", "A", 0.0, 35.0, 139.0), Station("B", "B", 3000.0, 35.02, 139.01)],
                curves=[Curve(800, 1600, 500, 80, 80, 80), Curve(2000, 2600, -700, 60, 60, 50)])


@pytest.fixture(scope="module")
def written(line, tmp_path_factory):
    defects = [Defect("kink", 1190, 1200, 8.0), Defect("dip", 400, 404, -6.0)]  # kink in the curve, 8 mm right
    track = true_track(line, seed=11, defects=defects, margin_m=100)
    path = recording_car_reference(tmp_path_factory.mktemp("ref") / "ref.csv.gz", line, track, seed=3)
    return track, path


def _truth_bp(track, g, key):
    return bandpass_distance(np.interp(g, track["chainage_m"], track[key]) * 1e3, 0.25)


def test_restored_waveforms_match_the_true_track(line, written):
    track, path = written
    ref = load_reference(path)
    assert ref.line_code == "R" and ref.grid_m == 0.25
    g = ref.chainage_m
    inner = (g > 150) & (g < 2850)  # away from the record's ends
    for ch, key in (("vertical", "vertical_m"), ("lateral", "lateral_m")):
        t = _truth_bp(track, g, key)
        r = bandpass_distance(ref.channels[f"{ch}_mm"], 0.25)
        # measured 2026-12-17: CC 0.9989 / 0.9984, RMSE 0.048 / 0.056 of the SD (vertical / lateral)
        assert cc(t[inner], r[inner]) > 0.995, ch
        assert rmse(t[inner], r[inner]) < 0.07 * np.std(t[inner]), ch


def test_signs_kink_to_the_right_and_dip_down(line, written):
    _, path = written
    ref = load_reference(path)
    g = ref.chainage_m
    kink = ref.channels["lateral_mm"][np.argmin(np.abs(g - 1195))]
    dip = ref.channels["vertical_mm"][np.argmin(np.abs(g - 402))]
    assert kink > 3.0  # + = right looking towards increasing chainage
    assert dip < -2.0  # + = rail higher
    # Japanese alignment (+ outward from the gauge): a kink to the right moves the left rail inward,
    # so the file's left-rail versine is negative there while the stored (+ right) one is positive
    raw = pd.read_csv(path, comment="#", compression="gzip")
    i = int(np.argmin(np.abs(raw["chainage_m"].to_numpy() - 1195)))
    curve_mm = -12500.0 / 500.0
    assert raw["left_alignment_versine_mm"][i] - (-curve_mm) < -3.0
    assert raw["right_alignment_versine_mm"][i] - curve_mm > 3.0
    assert ref.channels["left_alignment_versine_nocurve_mm"][np.argmin(np.abs(g - 1195))] > 3.0


def test_curve_component_is_removed_from_the_alignment_versine(line, written):
    _, path = written
    ref = load_reference(path)
    g = ref.chainage_m
    body = (g > 1000) & (g < 1500)  # circular part of R = 500 m: raw versine carries -12500/500 = -25 mm
    raw = 0.5 * (ref.channels["left_alignment_versine_mm"] + ref.channels["right_alignment_versine_mm"])
    assert np.mean(raw[body]) == pytest.approx(-25.0, abs=1.0)
    assert abs(np.mean(ref.channels["lateral_versine_mm"][body])) < 0.5


def test_alignment_sign_right_and_header_errors(line, written, tmp_path):
    _, path = written
    import gzip

    text = gzip.decompress(path.read_bytes()).decode()
    flipped = text.replace("# alignment_sign: outward", "# alignment_sign: right")
    ref_o = load_reference(path)
    ref_r = load_reference(flipped.encode())
    # with '+ = right' declared, the left rail keeps its sign: the centreline lateral changes
    assert not np.allclose(ref_o.channels["lateral_mm"], ref_r.channels["lateral_mm"], equal_nan=True)
    with pytest.raises(ReferenceError, match="line code"):
        load_reference("chainage_m,left_level_versine_mm\n" + "\n".join(f"{i},0" for i in range(20)))
    with pytest.raises(ReferenceError, match="chainage_m"):
        load_reference("# line: R\nx,left_level_versine_mm\n1,2\n")
    with pytest.raises(ReferenceError, match="non-numeric"):
        load_reference("# line: R\nchainage_m,left_level_versine_mm\n" + "\n".join(f"{i/4},0" for i in range(20)) + "\n5.25,abc\n")
    with pytest.raises(ReferenceError, match="increasing"):
        load_reference("# line: R\nchainage_m,gauge_mm\n" + "\n".join(f"{(i % 10) / 4},0" for i in range(20)))


def test_scores(line, written):
    track, path = written
    ref = load_reference(path)
    g = np.arange(500.0, 2500.0, 0.25)
    truth = _truth_bp(track, np.arange(0, 3000.25, 0.25), "vertical_m")
    est = np.interp(g, np.arange(0, 3000.25, 0.25), truth)
    s = score_against_reference(g, est, ref, "vertical", 500, 2500)
    assert s["n"] == len(g)
    # the truth itself against the reference restored from versines: measured CC 0.9988, RMSD
    # 4.93 %, RMSE 0.157 mm (3 m misplaced: CC 0.698, RMSD 77.8 %)
    assert s["cc"] > 0.9958 and s["rmsd_pct"] < 6.9 and s["rmse_mm"] < 0.2
    shifted = score_against_reference(g + 3.0, est, ref, "vertical", 500, 2500)  # 3 m misplaced
    assert shifted["cc"] < s["cc"] and shifted["rmse_mm"] > s["rmse_mm"]
    none = score_against_reference(g, est, ref, "vertical", 5000, 6000)
    assert none == {"rmsd_pct": None, "cc": None, "rmse_mm": None, "n": 0}


def test_align_to_reference_removes_a_residual_chainage_error(line, written):
    track, path = written
    ref = load_reference(path)
    true_c = np.arange(100.0, 2900.0, 0.25)
    tg = np.arange(0, 3000.25, 0.25)
    est = np.interp(true_c, tg, _truth_bp(track, tg, "vertical_m"))
    est = est + np.random.default_rng(4).normal(0, 0.05 * np.std(est), len(est))
    placed = true_c + 0.4 + 0.3 * np.sin(2 * np.pi * true_c / 1500.0)  # a smooth placement error
    from trackscope.ingest.reference import align_to_reference

    corrected, info = align_to_reference(placed, est, ref)
    inner = (true_c > 400) & (true_c < 2600)
    before = np.sqrt(np.mean((placed - true_c)[inner] ** 2))
    after = np.sqrt(np.mean((corrected - true_c)[inner] ** 2))
    assert info["n_used"] >= 10
    assert before > 0.4 and after < 0.05  # measured 0.452 -> 0.034 m
