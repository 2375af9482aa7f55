"""Vehicle parameters and rigid-body models against the dissertation (chapter 2 and 3 tables)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from trackscope.estimation.models import MODEL_NAMES, build_model, modes, natural_frequencies_hz
from trackscope.estimation.params import PRESETS, ParameterError, VehicleParams, load_vehicle

LOCAL = PRESETS["narrow-gauge-local"]


def rel(a, b):
    return abs(a - b) / abs(b)


def closed_form_2x2(m1, m2, k11, k12, k22):
    """Undamped frequencies [Hz] of a 2-DOF system diag(m1, m2), [[k11, k12], [k12, k22]]."""
    a, b = k11 / m1, k22 / m2
    disc = math.sqrt((a - b) ** 2 + 4 * k12**2 / (m1 * m2))
    return sorted(math.sqrt((a + b + s * disc) / 2) / (2 * math.pi) for s in (-1, 1))


# ------------------------------------------------------------------------------------ parameters
def test_presets_exist_and_are_valid():
    assert set(PRESETS) == {"narrow-gauge-local", "narrow-gauge-set1", "standard-gauge-set2"}
    for name, p in PRESETS.items():
        assert p.name == name
        assert load_vehicle(name) is p
        assert VehicleParams.from_dict(p.to_dict()) == p


def test_table_3_3_values_verbatim():
    assert LOCAL.car_body_mass_kg == 11571.5
    assert LOCAL.bogie_mass_kg == 2042.5
    assert LOCAL.car_body_pitch_inertia_kg_m2 == 416574
    assert LOCAL.bogie_pitch_inertia_kg_m2 == 1211
    assert LOCAL.primary_vertical_stiffness_n_per_m == 1.15e6
    assert LOCAL.secondary_lateral_damping_n_s_per_m == pytest.approx(17.6e3)
    assert LOCAL.half_car_body_base_m == 7.2 and LOCAL.half_wheelbase_m == 1.125


def test_table_4_1_mapping():
    s1, s2 = PRESETS["narrow-gauge-set1"], PRESETS["standard-gauge-set2"]
    # bogie frame alone, inertias about y (pitch) and z (yaw)
    assert (s1.bogie_mass_kg, s1.bogie_pitch_inertia_kg_m2, s1.bogie_yaw_inertia_kg_m2) == (3925, 2177, 2422)
    assert (s2.car_body_pitch_inertia_kg_m2, s2.car_body_roll_inertia_kg_m2) == (1229932, 29998)
    assert (s2.half_car_body_base_m, s2.half_wheelbase_m, s2.track_gauge_m) == (9.5, 1.28, 1.435)
    # per side -> both sides (see params docstring)
    assert s2.primary_vertical_stiffness_n_per_m == pytest.approx(2 * 1220e3)
    assert s2.secondary_lateral_damping_n_s_per_m == pytest.approx(2 * 16e3)


def test_set1_is_table_3_3_vehicle():
    """Table 3.3 = SET I with halved masses: the car-body modes must coincide."""
    f_local = natural_frequencies_hz(build_model(LOCAL, "4dof-vertical"))
    f_set1 = natural_frequencies_hz(build_model(PRESETS["narrow-gauge-set1"], "4dof-vertical"))
    assert f_set1[:2] == pytest.approx(f_local[:2], rel=1e-3)


@pytest.mark.parametrize("field", ["car_body_mass_kg", "primary_vertical_stiffness_n_per_m", "half_wheelbase_m"])
@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "heavy", True, None])
def test_bad_parameter_names_field(field, bad):
    d = LOCAL.to_dict()
    d[field] = bad
    with pytest.raises(ParameterError, match=field):
        load_vehicle(d)


def test_missing_and_unknown_fields():
    d = LOCAL.to_dict()
    del d["bogie_yaw_inertia_kg_m2"]
    with pytest.raises(ParameterError, match="bogie_yaw_inertia_kg_m2"):
        load_vehicle(d)
    with pytest.raises(ParameterError, match="car_body_mass"):
        load_vehicle({**LOCAL.to_dict(), "car_body_mass": 1.0})
    with pytest.raises(ParameterError, match="secondary_vertical_damping_n_s_per_m"):
        load_vehicle({**LOCAL.to_dict(), "secondary_vertical_damping_n_s_per_m": -5})
    with pytest.raises(ParameterError, match="wheel_radius_m"):
        load_vehicle({**LOCAL.to_dict(), "wheel_radius_m": 0})
    with pytest.raises(ParameterError, match="unknown vehicle preset"):
        load_vehicle("no-such-train")


def test_damping_zero_allowed_and_base_override(tmp_path):
    p = load_vehicle({"base": "narrow-gauge-local", "primary_vertical_damping_n_s_per_m": 0})
    assert p.primary_vertical_damping_n_s_per_m == 0.0
    assert p.car_body_mass_kg == LOCAL.car_body_mass_kg
    f = tmp_path / "my-car.json"
    f.write_text(json.dumps({**LOCAL.to_dict(), "name": "mine", "car_body_mass_kg": 12000}))
    q = load_vehicle(f)
    assert q.name == "mine" and q.car_body_mass_kg == 12000.0
    assert load_vehicle(str(f)) == q
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ParameterError, match="not valid JSON"):
        load_vehicle(tmp_path / "broken.json")


# ------------------------------------------------------------------------- natural frequencies
def test_table_3_4_vertical_4dof():
    f = natural_frequencies_hz(build_model(LOCAL, "4dof-vertical"))
    for got, table in zip(f[:3], (1.0594, 1.2699, 5.6804)):
        assert rel(got, table) < 1e-3
    # Independent closed form: symmetric (bounce) and antisymmetric (pitch) 2-DOF subsystems.
    p = LOCAL
    ks, kp, lc = p.secondary_vertical_stiffness_n_per_m, p.primary_vertical_stiffness_n_per_m, p.half_car_body_base_m
    sym = closed_form_2x2(p.car_body_mass_kg, 2 * p.bogie_mass_kg, 2 * ks, -2 * ks, 2 * ks + 4 * kp)
    anti = closed_form_2x2(p.car_body_pitch_inertia_kg_m2, 2 * p.bogie_mass_kg, 2 * ks * lc**2, -2 * ks * lc,
                           2 * ks + 4 * kp)
    assert f == pytest.approx(sorted(sym + anti), rel=1e-10)
    # Contradiction (documented): Table 3.4 repeats 5.6804 Hz for the 4th mode; the equations give
    # the antisymmetric bogie mode 0.1 % higher.
    assert f[3] == pytest.approx(anti[1], rel=1e-10)
    assert rel(f[3], 5.6804) > 1e-3


def test_table_3_6_lateral_4dof():
    f = natural_frequencies_hz(build_model(LOCAL, "4dof-lateral"))
    for got, table in zip(f, (0.8678, 1.0414, 9.8714, 9.8718)):
        assert rel(got, table) < 1e-3


def test_tables_3_9_and_3_11_bogie_rotation_rows():
    fv = natural_frequencies_hz(build_model(LOCAL, "6dof-vertical"))
    fl = natural_frequencies_hz(build_model(LOCAL, "6dof-lateral"))
    assert rel(fv[4], 7.8031) < 1e-3 and rel(fv[5], 7.8031) < 1e-3  # bogie pitch (both bogies)
    assert rel(fl[4], 14.2587) < 1e-3 and rel(fl[5], 14.2587) < 1e-3  # bogie yaw
    p = LOCAL
    pitch = math.sqrt(2 * p.primary_vertical_stiffness_n_per_m * p.half_wheelbase_m**2 / p.bogie_pitch_inertia_kg_m2)
    assert fv[5] == pytest.approx(pitch / (2 * math.pi), rel=1e-10)


def test_6dof_bounce_pitch_equal_4dof():
    """Eq. 2.15 has no coupling of bogie pitch, so the 6DOF car-body/bogie-bounce modes are the
    4DOF ones; Table 3.9's 1.0666/1.2788/5.9874/5.9925 Hz contradict the equations (documented)."""
    for direction in ("vertical", "lateral"):
        f4 = natural_frequencies_hz(build_model(LOCAL, f"4dof-{direction}"))
        f6 = natural_frequencies_hz(build_model(LOCAL, f"6dof-{direction}"))
        assert f6[:4] == pytest.approx(f4, rel=1e-10)
    f6 = natural_frequencies_hz(build_model(LOCAL, "6dof-vertical"))
    assert rel(f6[0], 1.0666) > 1e-3


def test_mode_labels_and_damped():
    m = build_model(LOCAL, "6dof-vertical")
    labels = [md["dominant_dof"] for md in modes(m)]
    assert labels[0] == "z_c" and labels[1] == "theta_c"
    assert set(labels[4:]) == {"theta_t1", "theta_t2"}
    fd = natural_frequencies_hz(m, damped=True)
    assert len(fd) >= 2 and np.all(fd[:2] < natural_frequencies_hz(m)[:2])


# ------------------------------------------------------------------- matrices vs the equations
def test_6dof_vertical_matrices_match_eq_2_13_to_2_16():
    p = LOCAL
    m = build_model(p, "6dof-vertical")
    ks, cs = p.secondary_vertical_stiffness_n_per_m, p.secondary_vertical_damping_n_s_per_m
    kp, cp = p.primary_vertical_stiffness_n_per_m, p.primary_vertical_damping_n_s_per_m
    lc, lt = p.half_car_body_base_m, p.half_wheelbase_m

    def printed(s, q):  # eq. 2.14 / 2.15 with (s, q) = (secondary, primary)
        return np.array([
            [2 * s, 0, -s, 0, -s, 0],
            [0, 2 * s * lc**2, -s * lc, 0, s * lc, 0],
            [-s, -s * lc, 2 * q + s, 0, 0, 0],
            [0, 0, 0, 2 * q * lt**2, 0, 0],
            [-s, s * lc, 0, 0, 2 * q + s, 0],
            [0, 0, 0, 0, 0, 2 * q * lt**2],
        ])

    def inp(q):  # eq. 2.16 pattern
        return np.array([[0, 0, 0, 0], [0, 0, 0, 0], [q, q, 0, 0], [lt * q, -lt * q, 0, 0],
                         [0, 0, q, q], [0, 0, lt * q, -lt * q]])

    assert m.K == pytest.approx(printed(ks, kp))
    assert m.C == pytest.approx(printed(cs, cp))
    # physics: stiffness on r, damping on r' (eq. 2.16 prints them swapped as D r + E r')
    assert m.K_in == pytest.approx(inp(kp))
    assert m.C_in == pytest.approx(inp(cp))
    assert np.diag(m.M) == pytest.approx([p.car_body_mass_kg, p.car_body_pitch_inertia_kg_m2, p.bogie_mass_kg,
                                          p.bogie_pitch_inertia_kg_m2, p.bogie_mass_kg, p.bogie_pitch_inertia_kg_m2])
    assert m.input_offsets_m == pytest.approx([lc + lt, lc - lt, -lc + lt, -lc - lt])


def test_lateral_uses_lateral_parameters():
    p = LOCAL
    m = build_model(p, "6dof-lateral")
    assert m.K[0, 0] == pytest.approx(2 * p.secondary_lateral_stiffness_n_per_m)
    assert m.K[3, 3] == pytest.approx(2 * p.primary_lateral_stiffness_n_per_m * p.half_wheelbase_m**2)
    assert m.M[1, 1] == p.car_body_yaw_inertia_kg_m2
    assert m.dof_names[:2] == ("y_c", "psi_c")


def test_4dof_input_matrices_eq_2_22():
    p = LOCAL
    m = build_model(p, "4dof-vertical")
    kp, cp = p.primary_vertical_stiffness_n_per_m, p.primary_vertical_damping_n_s_per_m
    assert m.K_in == pytest.approx(np.array([[0, 0], [0, 0], [2 * kp, 0], [0, 2 * kp]]))
    assert m.C_in == pytest.approx(np.array([[0, 0], [0, 0], [2 * cp, 0], [0, 2 * cp]]))
    assert m.K.shape == (4, 4) and m.dof_names == ("z_c", "theta_c", "z_t1", "z_t2")


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_static_equilibrium_and_symmetry(name):
    """A uniform rail rise moves the whole vehicle rigidly: K 1_q = K_in 1_r (and for C)."""
    m = build_model(LOCAL, name)
    assert np.allclose(m.K, m.K.T) and np.allclose(m.C, m.C.T)
    assert np.all(np.linalg.eigvalsh(m.K) > 0)
    trans = np.zeros(m.ndof)
    for body in m.body_index.values():
        trans[body["translation"]] = 1.0
    ones = np.ones(m.ninputs)
    assert m.K @ trans == pytest.approx(m.K_in @ ones)
    assert m.C @ trans == pytest.approx(m.C_in @ ones)


def test_pitch_sign_convention():
    """Front rail raised: the car body pitches nose-up (theta > 0), static solution."""
    for name in ("4dof-vertical", "6dof-vertical"):
        m = build_model(LOCAL, name)
        r = (m.input_offsets_m > 0).astype(float) * 0.01
        q = np.linalg.solve(m.K, m.K_in @ r)
        assert q[m.body_index["car_body"]["rotation"]] > 0
        assert q[m.body_index["front_bogie"]["translation"]] == pytest.approx(0.01)


def test_7dof_roll_sign_and_needs_roll_inertia():
    m = build_model(LOCAL, "7dof")
    # right rail raised at both bogies: right side up = roll negative (roll + is right side down)
    r = (m.input_lateral_offsets_m > 0).astype(float) * 0.01
    q = np.linalg.solve(m.K, m.K_in @ r)
    assert q[m.body_index["car_body"]["roll"]] < 0
    front = (m.input_offsets_m > 0).astype(float) * 0.01
    q = np.linalg.solve(m.K, m.K_in @ front)
    assert q[m.body_index["car_body"]["rotation"]] > 0
    with pytest.raises(ParameterError, match="car_body_roll_inertia_kg_m2"):
        build_model(LOCAL.replace(car_body_roll_inertia_kg_m2=None), "7dof")


def test_exact_model_equals_float_model():
    for name in MODEL_NAMES:
        mf = build_model(LOCAL, name)
        me = build_model(LOCAL, name, exact=True)
        for a, b in ((mf.M, me.M), (mf.K, me.K), (mf.C, me.C), (mf.K_in, me.K_in), (mf.C_in, me.C_in)):
            assert b.dtype == object
            assert np.allclose(a, b.astype(float), rtol=1e-14, atol=0)


def test_unknown_model():
    with pytest.raises(ValueError, match="unknown model"):
        build_model(LOCAL, "8dof")


def test_6dof_lateral_matrices_match_eq_2_31_to_2_33():
    p = LOCAL
    m = build_model(p, "6dof-lateral")
    ksh, kph = p.secondary_lateral_stiffness_n_per_m, p.primary_lateral_stiffness_n_per_m
    csh, cph = p.secondary_lateral_damping_n_s_per_m, p.primary_lateral_damping_n_s_per_m
    lb, lr = p.half_car_body_base_m, p.half_wheelbase_m

    def printed(s, q):  # eq. 2.31 / 2.32
        return np.array([
            [2 * s, 0, -s, 0, -s, 0],
            [0, 2 * s * lb**2, -s * lb, 0, s * lb, 0],
            [-s, -s * lb, 2 * q + s, 0, 0, 0],
            [0, 0, 0, 2 * q * lr**2, 0, 0],
            [-s, s * lb, 0, 0, 2 * q + s, 0],
            [0, 0, 0, 0, 0, 2 * q * lr**2],
        ])

    assert m.K == pytest.approx(printed(ksh, kph))
    assert m.C == pytest.approx(printed(csh, cph))
    assert m.K_in[3] == pytest.approx([lr * kph, -lr * kph, 0, 0])
    assert m.C_in[4] == pytest.approx([0, 0, cph, cph])


def test_7dof_matrices_match_corrected_eq_2_45():
    """Eq. 2.45 with its typos corrected (symmetric; front a, rear b, half-spacings d front /
    c rear) and roll taken right side down + (eq. 2.45 has left side down +)."""
    p = LOCAL
    m = build_model(p, "7dof")
    k = p.secondary_vertical_stiffness_n_per_m / 2
    kt = p.primary_vertical_stiffness_n_per_m
    a = b = p.half_car_body_base_m
    c = d = p.lateral_wheel_half_distance_m
    kL1 = kR1 = kL2 = kR2 = k
    # columns 5-7: z, phi (right side down +), theta; car point of corner (x, y): z - y phi + x theta
    K = np.zeros((7, 7))
    corner = [(kL1, d, a), (kR1, -d, a), (kL2, c, -b), (kR2, -c, -b)]  # (k, phi coefficient, theta coefficient)
    for i, (ki, fphi, fth) in enumerate(corner):
        K[i, i] = kt + ki
        K[i, 4:] = K[4:, i] = [-ki, -ki * fphi, -ki * fth]
    K[4, 4] = kL1 + kR1 + kL2 + kR2                                     # a*
    K[4, 5] = K[5, 4] = kL1 * d - kR1 * d + kL2 * c - kR2 * c             # b* (= 0 here)
    K[4, 6] = K[6, 4] = kL1 * a + kR1 * a - kL2 * b - kR2 * b             # c1* = c2*
    K[5, 5] = kL1 * d**2 + kR1 * d**2 + kL2 * c**2 + kR2 * c**2           # d*
    K[5, 6] = K[6, 5] = kL1 * a * d - kR1 * a * d - kL2 * b * c + kR2 * b * c  # e1* = e2*
    K[6, 6] = kL1 * a**2 + kR1 * a**2 + kL2 * b**2 + kR2 * b**2           # f*
    assert m.K == pytest.approx(K)
    assert m.K_in == pytest.approx(np.vstack([kt * np.eye(4), np.zeros((3, 4))]))  # eq. 2.46 D
    assert m.C_in == pytest.approx(np.vstack([p.primary_vertical_damping_n_s_per_m * np.eye(4), np.zeros((3, 4))]))
    assert np.diag(m.M) == pytest.approx([p.bogie_mass_kg / 2] * 4 + [
        p.car_body_mass_kg, p.car_body_roll_inertia_kg_m2, p.car_body_pitch_inertia_kg_m2])
