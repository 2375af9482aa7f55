"""Vehicle parameters for the rigid-body railway vehicle models.

Every field is in SI units and carries its unit in its name. The values are the ones that enter the
planar (pitch-plane / yaw-plane) models of the dissertation, chapter 2 (eq. 2.12-2.42):

* ``primary_*`` stiffness/damping is **per axle** (the symbol ``k_p``/``c_p`` of eq. 2.15/2.16): one
  bogie is carried by two of them, one at each axle, ``half_wheelbase_m`` fore and aft of the bogie
  centre.
* ``secondary_*`` stiffness/damping is **per bogie** (``k_s``/``c_s``): the car body is carried by two
  of them, ``half_car_body_base_m`` fore and aft of the car-body centre.
* ``bogie_mass_kg`` is the bogie frame alone: the wheelsets follow the rail below the primary
  suspension (spec log-format-v1, "Mapping Table 4.1").

The 7DOF full-car model (eq. 2.43-2.49) splits each of these between the two vehicle sides (see
:mod:`trackscope.estimation.models`).

Presets
-------
``narrow-gauge-local``
    Dissertation Table 3.3, verbatim (this is the parameter set behind Tables 3.4, 3.6, 3.9, 3.11).
``narrow-gauge-set1`` / ``standard-gauge-set2``
    Dissertation Table 4.1 SET I / SET II. Table 4.1 lists the multibody (one spring per vehicle
    side) values; Table 3.3 is SET I with every mass and inertia halved and the *same* stiffness
    and damping, i.e. Table 3.3 is a one-side model. So the planar per-axle / per-bogie values
    are **twice** the Table 4.1 spring values (both sides act together); we store the doubled
    values, so that SET I reproduces the car-body frequencies of Table 3.3 as it physically must.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import MISSING, asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Mapping


class ParameterError(ValueError):
    """Invalid vehicle parameters; the message names the offending field."""


#: Fields that must be present, finite and > 0.
_POSITIVE_FIELDS = (
    "car_body_mass_kg",
    "car_body_pitch_inertia_kg_m2",
    "car_body_yaw_inertia_kg_m2",
    "bogie_mass_kg",
    "bogie_pitch_inertia_kg_m2",
    "bogie_yaw_inertia_kg_m2",
    "primary_vertical_stiffness_n_per_m",
    "secondary_vertical_stiffness_n_per_m",
    "primary_lateral_stiffness_n_per_m",
    "secondary_lateral_stiffness_n_per_m",
    "half_car_body_base_m",
    "half_wheelbase_m",
)
#: Fields that must be present, finite and >= 0 (an undamped suspension is legitimate).
_NONNEGATIVE_FIELDS = (
    "primary_vertical_damping_n_s_per_m",
    "secondary_vertical_damping_n_s_per_m",
    "primary_lateral_damping_n_s_per_m",
    "secondary_lateral_damping_n_s_per_m",
)
#: Fields that may be ``None``; when given they must be finite and > 0.
_OPTIONAL_POSITIVE_FIELDS = (
    "car_body_roll_inertia_kg_m2",
    "bogie_roll_inertia_kg_m2",
    "wheelset_mass_kg",
    "track_gauge_m",
    "wheel_radius_m",
    "lateral_wheel_half_distance_m",
)


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of a railway vehicle for the rigid-body models (SI units).

    Attributes
    ----------
    name : str
        Preset name or a user label.
    car_body_mass_kg : float
        Car-body mass ``m_c``.
    car_body_pitch_inertia_kg_m2 : float
        Car-body moment of inertia about the lateral axis (``I_c`` in eq. 2.13, ``I_cy`` in Table 4.1).
    car_body_yaw_inertia_kg_m2 : float
        Car-body moment of inertia about the vertical axis (``I_c`` in eq. 2.30, ``I_cz``).
    bogie_mass_kg : float
        Mass of one bogie frame ``m_t`` (vertical) = ``m_b`` (lateral).
    bogie_pitch_inertia_kg_m2 : float
        Bogie moment of inertia about the lateral axis (``I_t``, ``I_by``).
    bogie_yaw_inertia_kg_m2 : float
        Bogie moment of inertia about the vertical axis (``I_b``, ``I_bz``).
    primary_vertical_stiffness_n_per_m, primary_vertical_damping_n_s_per_m : float
        ``k_p``, ``c_p``: primary vertical suspension **per axle** (both sides together).
    secondary_vertical_stiffness_n_per_m, secondary_vertical_damping_n_s_per_m : float
        ``k_s``, ``c_s``: secondary vertical suspension **per bogie** (both sides together).
    primary_lateral_stiffness_n_per_m, primary_lateral_damping_n_s_per_m : float
        ``k_ph``, ``c_ph``: primary lateral (horizontal) suspension per axle.
    secondary_lateral_stiffness_n_per_m, secondary_lateral_damping_n_s_per_m : float
        ``k_sh``, ``c_sh``: secondary lateral suspension per bogie.
    half_car_body_base_m : float
        ``l_c`` (= ``l_b`` in eq. 2.31): half the distance between the bogie centres.
    half_wheelbase_m : float
        ``l_t`` (= ``l_r`` in eq. 2.31): half the bogie wheelbase.
    car_body_roll_inertia_kg_m2 : float or None
        Car-body moment of inertia about the longitudinal axis (``I_cx``, ``I_r`` of eq. 2.44);
        needed only by the 7DOF model.
    bogie_roll_inertia_kg_m2 : float or None
        ``I_bx`` (informative; not used by the planar models).
    wheelset_mass_kg : float or None
        ``m_w`` (informative: the wheelsets follow the rail in the rigid-body models).
    track_gauge_m, wheel_radius_m : float or None
        Track gauge and nominal wheel radius (informative).
    lateral_wheel_half_distance_m : float or None
        Table 4.1 "lateral wheel distance": lateral distance of the wheel/spring line of one side from
        the vehicle centre line. The 7DOF model puts its left/right springs there (``c``, ``d`` of
        eq. 2.45).
    source : str
        Where the values come from.
    """

    name: str
    car_body_mass_kg: float
    car_body_pitch_inertia_kg_m2: float
    car_body_yaw_inertia_kg_m2: float
    bogie_mass_kg: float
    bogie_pitch_inertia_kg_m2: float
    bogie_yaw_inertia_kg_m2: float
    primary_vertical_stiffness_n_per_m: float
    primary_vertical_damping_n_s_per_m: float
    secondary_vertical_stiffness_n_per_m: float
    secondary_vertical_damping_n_s_per_m: float
    primary_lateral_stiffness_n_per_m: float
    primary_lateral_damping_n_s_per_m: float
    secondary_lateral_stiffness_n_per_m: float
    secondary_lateral_damping_n_s_per_m: float
    half_car_body_base_m: float
    half_wheelbase_m: float
    car_body_roll_inertia_kg_m2: float | None = None
    bogie_roll_inertia_kg_m2: float | None = None
    wheelset_mass_kg: float | None = None
    track_gauge_m: float | None = None
    wheel_radius_m: float | None = None
    lateral_wheel_half_distance_m: float | None = None
    source: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError("vehicle parameter 'name' must be a non-empty string")
        if not isinstance(self.source, str):
            raise ParameterError("vehicle parameter 'source' must be a string")
        for fname in _POSITIVE_FIELDS + _NONNEGATIVE_FIELDS + _OPTIONAL_POSITIVE_FIELDS:
            value = getattr(self, fname)
            if value is None:
                if fname in _OPTIONAL_POSITIVE_FIELDS:
                    continue
                raise ParameterError(f"vehicle parameter '{fname}' is missing")
            number = _as_number(fname, value)
            if fname in _NONNEGATIVE_FIELDS:
                if number < 0:
                    raise ParameterError(f"vehicle parameter '{fname}' must be >= 0, got {number!r}")
            elif number <= 0:
                raise ParameterError(f"vehicle parameter '{fname}' must be > 0, got {number!r}")
            # store plain floats (JSON ints, numpy scalars) without breaking frozenness
            object.__setattr__(self, fname, number)

    def to_dict(self) -> dict[str, Any]:
        """All fields as a JSON-able dict (same field names as accepted by :func:`load_vehicle`)."""
        return asdict(self)

    def replace(self, **changes: Any) -> "VehicleParams":
        """Copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, name: str | None = None) -> "VehicleParams":
        """Build from a mapping with the field names of this class.

        Unknown keys and missing required keys raise :class:`ParameterError` naming the key.
        The optional key ``"base"`` names a preset whose values fill the keys not given.
        """
        if not isinstance(data, Mapping):
            raise ParameterError("vehicle parameters must be a JSON object")
        data = dict(data)
        base = data.pop("base", None)
        known = {f.name for f in fields(cls)}
        for key in data:
            if key not in known:
                raise ParameterError(f"unknown vehicle parameter '{key}'")
        if base is not None:
            if not isinstance(base, str) or base not in PRESETS:
                raise ParameterError(f"vehicle parameter 'base' must be one of {sorted(PRESETS)}, got {base!r}")
            merged = PRESETS[base].to_dict()
            merged["source"] = f"{merged['source']}; modified"
            merged["name"] = f"{base}-modified"
            merged.update(data)
            data = merged
        data.setdefault("name", name or "custom")
        for f in fields(cls):
            if f.default is MISSING and f.name not in data:
                raise ParameterError(f"vehicle parameter '{f.name}' is missing")
        return cls(**data)


def _as_number(fname: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        raise ParameterError(f"vehicle parameter '{fname}' must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"vehicle parameter '{fname}' must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ParameterError(f"vehicle parameter '{fname}' must be finite, got {value!r}")
    return number


_KN = 1e3  # tables give kN/m and kN s/m

#: Table 3.3 (dissertation), verbatim.
_NARROW_GAUGE_LOCAL = VehicleParams(
    name="narrow-gauge-local",
    car_body_mass_kg=11571.5,
    car_body_pitch_inertia_kg_m2=416574.0,
    # Table 3.3 gives one car-body inertia I_c, used for both pitch (eq. 2.13) and yaw (eq. 2.30);
    # with it the lateral model reproduces Table 3.6 exactly.
    car_body_yaw_inertia_kg_m2=416574.0,
    bogie_mass_kg=2042.5,
    bogie_pitch_inertia_kg_m2=1211.0,
    bogie_yaw_inertia_kg_m2=1211.0,
    primary_vertical_stiffness_n_per_m=1150 * _KN,
    primary_vertical_damping_n_s_per_m=115 * _KN,
    secondary_vertical_stiffness_n_per_m=290 * _KN,
    secondary_vertical_damping_n_s_per_m=29 * _KN,
    primary_lateral_stiffness_n_per_m=3840 * _KN,
    primary_lateral_damping_n_s_per_m=384 * _KN,
    secondary_lateral_stiffness_n_per_m=176 * _KN,
    secondary_lateral_damping_n_s_per_m=17.6 * _KN,
    half_car_body_base_m=7.2,
    half_wheelbase_m=1.125,
    # Not in Table 3.3. Table 3.3's masses are exactly half of Table 4.1 SET I (same vehicle, one
    # side), so the roll inertia is half of SET I's I_cx; gauge and wheel data as SET I.
    car_body_roll_inertia_kg_m2=33326.0 / 2,
    track_gauge_m=1.067,
    wheel_radius_m=0.405,
    lateral_wheel_half_distance_m=0.55,
    source="dissertation Table 3.3 (roll inertia, gauge, wheel data derived from Table 4.1 SET I)",
)


def _table_4_1(name: str, col: dict[str, float], source: str) -> VehicleParams:
    sides = 2.0  # Table 4.1 spring values are per vehicle side; the planar models need both sides
    return VehicleParams(
        name=name,
        car_body_mass_kg=col["m_c"],
        car_body_pitch_inertia_kg_m2=col["I_cy"],
        car_body_yaw_inertia_kg_m2=col["I_cz"],
        car_body_roll_inertia_kg_m2=col["I_cx"],
        bogie_mass_kg=col["m_b"],
        bogie_pitch_inertia_kg_m2=col["I_by"],
        bogie_yaw_inertia_kg_m2=col["I_bz"],
        bogie_roll_inertia_kg_m2=col["I_bx"],
        wheelset_mass_kg=col["m_w"],
        primary_vertical_stiffness_n_per_m=sides * col["k_p"] * _KN,
        primary_vertical_damping_n_s_per_m=sides * col["c_p"] * _KN,
        secondary_vertical_stiffness_n_per_m=sides * col["k_s"] * _KN,
        secondary_vertical_damping_n_s_per_m=sides * col["c_s"] * _KN,
        primary_lateral_stiffness_n_per_m=sides * col["k_ph"] * _KN,
        primary_lateral_damping_n_s_per_m=sides * col["c_ph"] * _KN,
        secondary_lateral_stiffness_n_per_m=sides * col["k_sh"] * _KN,
        secondary_lateral_damping_n_s_per_m=sides * col["c_sh"] * _KN,
        half_car_body_base_m=col["l_c"],
        half_wheelbase_m=col["l_t"],
        track_gauge_m=col["gauge"],
        wheel_radius_m=col["r_w"],
        lateral_wheel_half_distance_m=col["b_w"],
        source=source,
    )


#: Table 4.1 SET I (dissertation); stiffness/damping doubled (per side -> both sides).
_SET1 = _table_4_1(
    "narrow-gauge-set1",
    dict(m_c=23143, I_cx=33326, I_cy=833148, I_cz=833148, m_b=3925, I_bx=1105, I_by=2177, I_bz=2422,
         m_w=1645, k_p=1150, k_s=290, c_p=115, c_s=29, k_ph=3840, k_sh=176, c_ph=384, c_sh=17.6,
         l_c=7.2, l_t=1.125, gauge=1.067, r_w=0.405, b_w=0.55),
    "dissertation Table 4.1 SET I (spring/damper values x2: per side -> both sides)",
)
#: Table 4.1 SET II (dissertation); stiffness/damping doubled (per side -> both sides).
_SET2 = _table_4_1(
    "standard-gauge-set2",
    dict(m_c=20000, I_cx=29998, I_cy=1229932, I_cz=1229932, m_b=2615, I_bx=1722, I_by=1476, I_bz=3076,
         m_w=1200, k_p=1220, k_s=430, c_p=122, c_s=25, k_ph=3884, k_sh=160, c_ph=388.4, c_sh=16,
         l_c=9.5, l_t=1.28, gauge=1.435, r_w=0.46, b_w=0.75),
    "dissertation Table 4.1 SET II (spring/damper values x2: per side -> both sides)",
)

#: Named vehicle presets.
PRESETS: dict[str, VehicleParams] = {p.name: p for p in (_NARROW_GAUGE_LOCAL, _SET1, _SET2)}

#: Preset used when a run's metadata names no vehicle.
DEFAULT_PRESET = "narrow-gauge-local"


def load_vehicle(spec: "str | Mapping[str, Any] | VehicleParams | os.PathLike[str] | None") -> VehicleParams:
    """Resolve a vehicle specification to validated :class:`VehicleParams`.

    Parameters
    ----------
    spec : str, dict, VehicleParams, os.PathLike or None
        A preset name (see :data:`PRESETS`), a mapping with the field names of
        :class:`VehicleParams` (optionally ``"base": "<preset>"`` to start from a preset), a path
        to a JSON file holding such an object, an existing :class:`VehicleParams`, or ``None``
        for :data:`DEFAULT_PRESET`.

    Returns
    -------
    VehicleParams

    Raises
    ------
    ParameterError
        Unknown preset, unreadable file, or an invalid field (the message names it).
    """
    if spec is None:
        return PRESETS[DEFAULT_PRESET]
    if isinstance(spec, VehicleParams):
        return spec
    if isinstance(spec, Mapping):
        return VehicleParams.from_dict(spec)
    if isinstance(spec, str) and spec in PRESETS:
        return PRESETS[spec]
    if isinstance(spec, (str, os.PathLike)):
        path = Path(spec)
        if path.suffix.lower() == ".json" or path.is_file():
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except OSError as exc:
                raise ParameterError(f"cannot read vehicle file {str(path)!r}: {exc.strerror or exc}") from None
            except json.JSONDecodeError as exc:
                raise ParameterError(f"vehicle file {str(path)!r} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
            return VehicleParams.from_dict(data, name=path.stem)
        raise ParameterError(f"unknown vehicle preset {str(spec)!r}; presets: {', '.join(sorted(PRESETS))}")
    raise ParameterError(f"cannot interpret vehicle specification of type {type(spec).__name__}")
