"""Defects built into a simulated true track: the one type of both simulators.

Sign convention (the profile's own, docs/ARCHITECTURE.md): ``amplitude_mm`` is the signed value the
defect adds to the profile at its centre -- vertical ``+`` = rail higher (a dip is negative, a
hump positive), lateral ``+`` = to the right (of the running direction for
:func:`trackscope.simulate.run.simulate_run`, looking towards increasing chainage for a line).
Positions are on the axis of the profile the defect is applied to: the sensor's distance since the
log start for ``simulate_run``, the line's chainage for ``true_track`` / ``simulate_line_run``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

__all__ = ["Defect", "apply_defects", "KINDS"]

#: Defect kinds and the profile channel each one changes (degradation: both).
KINDS = {"dip": "vertical", "hump": "vertical", "kink": "lateral", "degradation": None}


@dataclass(frozen=True)
class Defect:
    """A defect of a simulated track.

    Attributes
    ----------
    kind : {"dip", "hump", "kink", "degradation"}
        ``dip`` / ``hump``: vertical raised-cosine depression / crest over ``start_m``..``end_m``;
        ``kink``: lateral raised-cosine offset; ``degradation``: the irregularity between
        ``start_m`` and ``end_m`` grows by ``growth_per_day`` (relative) per day, with 100 m ramps.
    start_m, end_m : float
        Extent, m (a dip, hump or kink is centred between them; its base length is
        ``end_m - start_m``).
    amplitude_mm : float
        Signed value added to the profile at the centre on day 0, mm (module docstring: a dip is
        negative, a hump positive, a kink + = right). Unused by ``degradation``.
    growth_per_day : float
        Relative growth per day (``amplitude * (1 + growth_per_day * day)``), all kinds.
    """

    kind: str
    start_m: float
    end_m: float
    amplitude_mm: float = 0.0
    growth_per_day: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"defect kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if not self.end_m > self.start_m:
            raise ValueError(f"defect {self.kind}: end_m must be greater than start_m")
        if (self.kind == "dip" and self.amplitude_mm > 0) or (self.kind == "hump" and self.amplitude_mm < 0):
            raise ValueError(f"defect {self.kind}: amplitude_mm {self.amplitude_mm:g} has the wrong sign "
                             "(vertical + = rail higher: a dip is negative, a hump positive)")

    @property
    def channel(self) -> str | None:
        """``"vertical"`` or ``"lateral"`` (None for a degradation, which scales both)."""
        return KINDS[self.kind]

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "channel": self.channel, "start_m": self.start_m, "end_m": self.end_m,
                "amplitude_mm": self.amplitude_mm, "growth_per_day": self.growth_per_day}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Defect":
        """A defect from the JSON / command-line form.

        Accepts ``{"kind" | "type", "start_m", "end_m" | "at_m", "length_m", "amplitude_mm" |
        "depth_mm", "growth_per_day"}``. For a dip or a hump ``amplitude_mm`` / ``depth_mm`` may
        be given as a size (its sign comes from the kind: ``dip:400:8:5`` is 8 mm deep); a kink's
        amplitude keeps its sign (+ = right).
        """
        d = dict(d)
        kind = d.pop("kind", None) or d.pop("type", None)
        if "at_m" in d:
            at, length = float(d.pop("at_m")), float(d.pop("length_m", 5.0))
            d["start_m"], d["end_m"] = at - 0.5 * length, at + 0.5 * length
        amp = float(d.pop("depth_mm", d.pop("amplitude_mm", 0.0)))
        if kind == "dip":
            amp = -abs(amp)
        elif kind == "hump":
            amp = abs(amp)
        try:
            return cls(kind=kind, amplitude_mm=amp, **{k: float(v) for k, v in d.items()})
        except TypeError as exc:
            raise ValueError(f"invalid defect {d!r}: {exc}") from None


def apply_defects(x_m, profile_m, defects: Iterable[Defect], channel: str, offset_m: float = 0.0,
                  day: float = 0.0) -> np.ndarray:
    """Add the defects of one channel (and every degradation) to a profile, in the given order.

    Parameters
    ----------
    x_m, profile_m : ndarray, shape (p,)
        Profile positions (m) and values (m).
    defects : iterable of Defect
    channel : {"vertical", "lateral"}
    offset_m : float
        Profile-axis position of the defects' zero (e.g. the sensor's position at the log start).
    day : float
        Days since the track's reference state (grows the defects and the degradations).

    Returns
    -------
    ndarray, shape (p,)
        A copy: ``profile + a (1 + cos(pi (x - c) / half)) / 2`` over ``|x - c| < half`` for every
        local defect (``a`` grown by day), times ``1 + (grow - 1) w`` for every degradation
        (``w`` ramps 0..1 over 100 m at its ends), m.
    """
    x = np.asarray(x_m, dtype=float)
    out = np.array(profile_m, dtype=float)
    for dfc in defects:
        grow = 1.0 + dfc.growth_per_day * day
        a, b = offset_m + dfc.start_m, offset_m + dfc.end_m
        if dfc.kind == "degradation":
            w = np.clip(np.minimum(x - a, b - x) / 100.0, 0.0, 1.0)  # 100 m ramps
            out *= 1.0 + (grow - 1.0) * w
        elif dfc.channel == channel:
            mid, half = 0.5 * (a + b), 0.5 * (b - a)
            shape = np.where(np.abs(x - mid) < half, 0.5 * (1 + np.cos(math.pi * (x - mid) / half)), 0.0)
            out += grow * dfc.amplitude_mm * 1e-3 * shape
    return out
