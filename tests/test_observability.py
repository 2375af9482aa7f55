"""Observability (dissertation section 2.2, Tables 2.1-2.8) and the ``trackscope observability`` command."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from trackscope.cli import main
from trackscope.estimation.models import MechanicalModel, build_model
from trackscope.estimation.observability import (
    analyze,
    candidate_sensors,
    minimal_sensor_sets,
    observability_rank,
)
from trackscope.estimation.params import PRESETS
from trackscope.estimation.statespace import Sensor, build_state_space

LOCAL = PRESETS["narrow-gauge-local"]


def sensors(text: str) -> list[Sensor]:
    return [Sensor.parse(s) for s in text.split(",")]


def observed(model_name, formulation, sensor_text, **kw):
    m = build_model(LOCAL, model_name)
    return set(analyze(build_state_space(m, formulation, sensors(sensor_text)), **kw).observable_states)


# ------------------------------------------------------------------------------ hand checks
def quarter_car() -> MechanicalModel:
    """One mass on one spring/damper over one profile input: m z'' + c z' + k z = k r + c r'."""
    m, c, k = 1000.0, 2000.0, 4.0e5
    return MechanicalModel(
        name="quarter", direction="vertical", M=np.array([[m]]), C=np.array([[c]]), K=np.array([[k]]),
        K_in=np.array([[k]]), C_in=np.array([[c]]), dof_names=("z",), input_names=("r",),
        input_offsets_m=np.zeros(1), input_lateral_offsets_m=np.zeros(1),
        body_index={"car_body": {"translation": 0}},
    )


@pytest.mark.parametrize("method", ["exact", "svd"])
def test_quarter_car_by_hand(method):
    """x = [z, z', r, r', r'']; y = z'' = (k (r - z) + c (r' - z')) / m.

    y, y', y'' ... only ever see the differences e = r - z, e' and r'' (y' = (k e' + c e'')/m with
    e'' = r'' - z'' = r'' - y): a common shift of (z, r) or of (z', r') is invisible, so the rank is
    3 of 5 and the only individual state that is observable is r''.
    """
    ss = build_state_space(quarter_car(), "a", [Sensor("acc", "car_body")])
    res = analyze(ss, method=method)
    assert res.rank == 3
    assert res.observable_states == ("r_ddot",)
    assert analyze(ss, method=method, criterion="row_space").observable == res.observable


@pytest.mark.parametrize("name", ["4dof-vertical", "6dof-vertical", "6dof-lateral", "7dof"])
def test_rigid_shift_is_invisible(name):
    """Raising rails and vehicle together by a constant changes no acceleration and no rate: the
    vector [q = 1 (translations), q' = 0, r = 1, r' = 0 (, r'' = 0)] is in the kernel of every O."""
    m = build_model(LOCAL, name)
    for f in ("conventional", "augmented", "a"):
        ss = build_state_space(m, f, candidate_sensors(m))
        x0 = np.zeros(ss.n_states)
        for body in m.body_index.values():
            x0[body["translation"]] = 1.0
        x0[ss.input_state_indices(0)] = 1.0
        # A x0 = 0 and H x0 = 0, hence H A^k x0 = 0 for every block of O
        assert np.abs(ss.A @ x0).max() < 1e-9 * np.abs(ss.A).max()
        assert np.abs(ss.H @ x0).max() < 1e-9 * np.abs(ss.H).max()
        assert not analyze(ss, method="svd").fully_observable


@pytest.mark.parametrize("name", ["4dof-vertical", "6dof-lateral"])
def test_profile_never_observable(name):
    """The profile r itself is unobservable from accelerations and rates, for every sensor subset."""
    m = build_model(LOCAL, name, exact=True)
    cands = candidate_sensors(m)
    for f in ("conventional", "augmented", "a"):
        for k in range(1, len(cands) + 1):
            for combo in itertools.combinations(cands, k):
                ss = build_state_space(m, f, combo)
                res = analyze(ss)
                assert not any(res.observable[i] for i in ss.input_state_indices(0)), (f, combo)
                assert res.rank < res.n_states


def test_profile_unobservable_7dof_all_sensors():
    m = build_model(LOCAL, "7dof")
    for f in ("conventional", "augmented", "a"):
        ss = build_state_space(m, f, candidate_sensors(m))
        res = analyze(ss)
        assert not any(res.observable[i] for i in ss.input_state_indices(0))


# --------------------------------------------------------------------- Tables 2.1 - 2.8
CB6 = "car_body:acc,car_body:rate"
ROWS_6 = {
    "M4": "car_body:acc,car_body:rate,front_bogie:rate,rear_bogie:rate",
    "M6": "front_bogie:acc,rear_bogie:acc,front_bogie:rate,rear_bogie:rate",
    "M2": "car_body:acc,car_body:rate,front_bogie:acc,rear_bogie:acc,front_bogie:rate,rear_bogie:rate",
}


@pytest.mark.parametrize("direction,t,r", [("vertical", "z", "r"), ("lateral", "y", "s")])
def test_tables_2_3_and_2_4(direction, t, r):
    """4DOF (Table 2.3 / 2.4; the lateral model "gives the same results", section 2.4.4)."""
    rot, b = ("theta", "t") if direction == "vertical" else ("psi", "b")
    name = f"4dof-{direction}"
    ddot_r = {f"{r}_1_ddot", f"{r}_2_ddot"}
    all_ddot_q = {f"{t}_c_ddot", f"{rot}_c_ddot", f"{t}_{b}1_ddot", f"{t}_{b}2_ddot"}
    cb, bg = "car_body:acc,car_body:rate", "front_bogie:acc,rear_bogie:acc"
    for meas, base in ((cb, {f"{rot}_c_dot"}), (bg, set()), (f"{cb},{bg}", {f"{rot}_c_dot"})):
        assert observed(name, "augmented", meas) == base  # Table 2.3 ("Nil" for the bogies)
        assert observed(name, "a", meas) == base | ddot_r  # Table 2.4 Approach (a)
        assert observed(name, "b", meas) == base | all_ddot_q | ddot_r  # Table 2.4 Approach (b)


@pytest.mark.parametrize("direction,t,r", [("vertical", "z", "r"), ("lateral", "y", "s")])
def test_tables_2_1_2_2_2_5_2_6(direction, t, r):
    rot, b = ("theta", "t") if direction == "vertical" else ("psi", "b")
    name = f"6dof-{direction}"
    rates = {f"{rot}_c_dot", f"{rot}_{b}1_dot", f"{rot}_{b}2_dot"}
    bogie_rates = {f"{rot}_{b}1_dot", f"{rot}_{b}2_dot"}
    ddot_r = {f"{r}_{i}_ddot" for i in ("1a", "1b", "2a", "2b")}
    ddot_q = {f"{d}_ddot" for d in build_model(LOCAL, name).dof_names}
    expected = {"M4": rates, "M6": bogie_rates, "M2": rates}
    for row, meas in ROWS_6.items():
        assert observed(name, "augmented", meas) == expected[row]  # Tables 2.1 / 2.5
        assert observed(name, "a", meas) == expected[row] | ddot_r  # Tables 2.2 / 2.6 (a)
        assert observed(name, "b", meas) == expected[row] | ddot_q | ddot_r  # Tables 2.2 / 2.6 (b)
    # M1 (car body only): r'' not observable in the 6DOF model (section 3.4.3.1)
    assert not observed(name, "a", CB6) & ddot_r


def test_tables_2_7_and_2_8():
    corners = "front_bogie_left:acc,front_bogie_right:acc,rear_bogie_left:acc,rear_bogie_right:acc"
    rates = "car_body:rate[roll],car_body:rate[pitch]"
    body_rates = {"phi_c_dot", "theta_c_dot"}
    u2 = {f"u_{c}_ddot" for c in ("L1", "R1", "L2", "R2")}
    w2 = {f"w_{c}_ddot" for c in ("L1", "R1", "L2", "R2")}
    cb2 = {"z_c_ddot", "phi_c_ddot", "theta_c_ddot"}
    rows = [  # (measurements, Table 2.7, Table 2.8 (a))
        (f"car_body:acc,{rates},{corners}", body_rates, body_rates | u2),
        (f"{rates},{corners}", body_rates, body_rates | u2),
        (f"car_body:acc,{rates}", body_rates, body_rates),
        (rates, body_rates, body_rates),
        (f"car_body:acc,{corners}", set(), u2),
        (corners, set(), u2),
    ]
    for meas, t27, t28a in rows:
        assert observed("7dof", "augmented", meas) == t27
        assert observed("7dof", "a", meas) == t28a
    assert observed("7dof", "b", f"car_body:acc,{rates},{corners}") == body_rates | w2 | cb2 | u2
    assert observed("7dof", "b", corners) == w2 | cb2 | u2
    # Contradiction (documented): Table 2.8 (b) lists the corner w'' as observable from car-body
    # sensors alone. With the railway geometry (same lateral spacing at both bogies) the corner
    # "warp" motion exerts no net force or moment on the car body, so it cannot be.
    assert observed("7dof", "b", f"car_body:acc,{rates}") == body_rates | cb2


# --------------------------------------------------------------------------- consistency
@pytest.mark.parametrize("name", ["4dof-vertical", "6dof-vertical", "7dof"])
def test_column_exclusion_equals_row_space_and_svd(name):
    m = build_model(LOCAL, name)
    cands = candidate_sensors(m)
    rng = np.random.default_rng(3)
    for f in ("conventional", "augmented", "a", "b"):
        for _ in range(6):
            k = int(rng.integers(2, len(cands) + 1))
            combo = [cands[i] for i in sorted(rng.choice(len(cands), size=k, replace=False))]
            ss = build_state_space(m, f, combo)
            ce = analyze(ss)
            assert analyze(ss, criterion="row_space").observable == ce.observable
            sv = analyze(ss, method="svd")
            assert sv.observable == ce.observable
            assert analyze(ss, method="svd", criterion="row_space").observable == ce.observable
            assert observability_rank(ss) == ce.rank


def test_single_accelerometer_position():
    """One car-body accelerometer makes r'' of a bogie observable only exactly above that bogie
    (x = +-l_c); at the centre or slightly off it, no r'' is observable (4DOF models)."""
    for name, r in (("4dof-vertical", "r"), ("4dof-lateral", "s")):
        assert observed(name, "a", "car_body:acc@7.2") == {f"{r}_1_ddot"}
        assert observed(name, "a", "car_body:acc@-7.2") == {f"{r}_2_ddot"}
        assert not observed(name, "a", "car_body:acc@7.1") & {f"{r}_1_ddot", f"{r}_2_ddot"}
        assert not observed(name, "a", "car_body:acc") & {f"{r}_1_ddot", f"{r}_2_ddot"}
        assert observed(name, "a", "car_body:acc@7.2", method="svd") == {f"{r}_1_ddot"}


# ------------------------------------------------------------------------- minimal sets
def test_minimal_sets_4dof():
    for name in ("4dof-vertical", "4dof-lateral"):
        m = build_model(LOCAL, name)
        found = minimal_sensor_sets(m, "a")
        labels = {frozenset(s.label for s in st) for st in found}
        # two unknown inputs need two sensors; every pair of the four centred sensors is enough
        cands = [s.label for s in candidate_sensors(m)]
        assert labels == {frozenset(p) for p in itertools.combinations(cands, 2)}
        assert {frozenset(s.label for s in st) for st in minimal_sensor_sets(m, "b")} == labels


def test_minimal_sets_6dof_need_both_bogie_gyros():
    """r_ja - r_jb drives only the pitch of bogie j, which only that bogie's gyro sees (centred
    accelerometers do not see pitch): every minimal set holds both bogie gyros."""
    m = build_model(LOCAL, "6dof-vertical")
    found = minimal_sensor_sets(m, "a")
    assert found and all({"front_bogie:rate", "rear_bogie:rate"} <= {s.label for s in st} for st in found)
    assert all(len(st) == 4 for st in found)
    # ... and an accelerometer ahead of the front bogie centre replaces the front bogie gyro
    ss = build_state_space(m, "a", sensors("car_body:acc,car_body:rate,front_bogie:acc@1.125,rear_bogie:rate"))
    res = analyze(ss)
    assert all(res.observable[i] for i in ss.input_state_indices(2))


# ------------------------------------------------------------------------------------ CLI
def test_cli_json(capsys):
    assert main(["observability", "--model", "4dof-vertical", "--json", "--minimal"]) == 0
    doc = json.loads(capsys.readouterr().out)
    (entry,) = doc["models"]
    assert entry["model"] == "4dof-vertical" and doc["vehicle"] == "narrow-gauge-local"
    first = entry["rows"][0]
    assert first["measurements"] == ["car_body:acc", "car_body:rate"]
    assert set(first["results"]["a"]["observable_states"]) == {"theta_c_dot", "r_1_ddot", "r_2_ddot"}
    assert first["results"]["augmented"]["observable_states"] == ["theta_c_dot"]
    assert len(entry["minimal_sensor_sets"]["a"]) == 6


def test_cli_text_and_errors(capsys):
    assert main(["observability", "--model", "6dof-lateral", "--formulation", "augmented,a,b"]) == 0
    out = capsys.readouterr().out
    assert "Table 2.5 shape" in out and "Table 2.6 shape" in out and "Approach (b)" in out
    assert "psi_b1' psi_b2'" in out
    assert main(["observability", "--model", "4dof-vertical", "--sensors", "car_body:acc@7.2",
                 "--formulation", "a"]) == 0
    assert "z_c''@7.2" in capsys.readouterr().out
    assert main(["observability", "--model", "4dof-vertical", "--formulation", "a", "--minimal", "--json",
                 "--candidates", "car_body:acc@7.2,car_body:acc@-7.2,car_body:rate"]) == 0
    found = json.loads(capsys.readouterr().out)["models"][0]["minimal_sensor_sets"]["a"]
    assert sorted(map(sorted, found)) == sorted(map(sorted, [
        ["car_body:acc@x=7.2", "car_body:acc@x=-7.2"], ["car_body:acc@x=7.2", "car_body:rate"],
        ["car_body:acc@x=-7.2", "car_body:rate"]]))
    assert main(["observability", "--model", "9dof"]) == 2
    assert main(["observability", "--model", "4dof-vertical", "--sensors", "front_bogie:rate"]) == 2
    assert main(["observability", "--vehicle", "no-such-train"]) == 2
    assert main(["observability", "--formulation", "z"]) == 2
    err = capsys.readouterr().err
    assert "unknown model" in err and "no rotation" in err and "unknown vehicle preset" in err
