"""Channels along chainage beyond the spec's profile: the line's measure set and ride quality.

Called by :func:`trackscope.pipeline.analyze_run` once the profile is on its grid. Everything here is
computed from what the pipeline already has -- the band-limited profile (measure set,
:mod:`trackscope.track.measures`) and the oriented car-body accelerations of each piece (ride
quality, :mod:`trackscope.track.ride`, model-free) -- and put on the profile's own grid, so reports
and pages can plot every channel against the same chainage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from trackscope.results import Exceedance
from trackscope.track.measures import Measures, compute_measures
from trackscope.track.ride import RideExceedance, find_ride_exceedances, ride_filter, ride_on_grid, ride_thresholds

__all__ = ["RIDE_COLUMNS", "RunChannels", "run_channels"]

#: Ride-quality columns of :attr:`RunChannels.frame`, m/s^2 (lateral in the line's up frame).
RIDE_COLUMNS = {"vertical": "ride_vertical_mps2", "lateral": "ride_lateral_mps2"}
#: Below this speed the ride samples are not put on the grid (a standing train piles samples up on one point).
_MIN_RIDE_SPEED_MPS = 0.5


@dataclass
class RunChannels:
    """Result of :func:`run_channels`.

    Attributes
    ----------
    frame : pandas.DataFrame
        ``distance_m`` (the profile's grid) + the measure set's columns (mm) + :data:`RIDE_COLUMNS`.
    measures : Measures
    ride_exceedances : list of RideExceedance
    ride_thresholds : dict
        The thresholds used (JSON form; ``confirmed`` says whether they are checked figures).
    """

    frame: pd.DataFrame
    measures: Measures
    ride_exceedances: list[RideExceedance] = field(default_factory=list)
    ride_thresholds: dict[str, Any] = field(default_factory=dict)

    @property
    def exceedances(self) -> list[Exceedance]:
        return self.measures.exceedances

    def summary(self) -> dict[str, Any]:
        """JSON-able: measure set, resolution, 200 m SDs, ride thresholds and exceedances."""
        return {**self.measures.summary(), "ride_thresholds": self.ride_thresholds,
                "ride_exceedances": [e.to_dict() for e in self.ride_exceedances]}


def run_channels(pieces, profile: pd.DataFrame, *, line=None, table=None, referenced=False, direction=None,
                 band_m=(6.0, 60.0), grid_m=0.25) -> RunChannels:
    """The measure set's channels and ride quality of one analysed run on its profile grid.

    Parameters
    ----------
    pieces : iterable of trackscope.pipeline.PieceAnalysis
        The pipeline's pieces: ``.piece`` a :class:`trackscope.ingest.prepare.Piece`, ``.chainage_m``
        its per-sample chainage (m) or None when the run is not on the line.
    profile : pandas.DataFrame
        The run's profile (``distance_m``, ``speed_kmh``, ``vertical_mm``, ``lateral_mm``).
    line : trackscope.track.line.Line, optional
        Gives the measure set, the ride thresholds, curvature and line speed (used only when the run is
        ``referenced``, except for the set and thresholds).
    table : ToleranceTable, optional
        The line's limits.
    referenced : bool
        True when ``profile.distance_m`` is the line's chainage.
    direction : {"up", "down"} or None
        A down run's lateral ride acceleration is flipped into the up frame, like its profile.
    band_m : (float, float)
        The estimate's band, m.
    grid_m : float

    Returns
    -------
    RunChannels
    """
    pos = profile["distance_m"].to_numpy(dtype=float)
    speed = profile["speed_kmh"].to_numpy(dtype=float)
    placed_line = line if referenced else None
    in_curve = line_speed = None
    if placed_line is not None and pos.size:
        in_curve = np.abs(np.asarray(placed_line.curvature_at(pos), dtype=float)) > 0.0
        line_speed = np.asarray(placed_line.speed_limit_at(pos), dtype=float)
    measure_set = line.measure_set() if line is not None else None
    spec = getattr(line, "measures", None) or {}
    measures = compute_measures(pos, profile["vertical_mm"].to_numpy(), profile["lateral_mm"].to_numpy(), speed,
                                measure_set=measure_set, table=table, grid_m=grid_m, analysed_band_m=band_m,
                                in_curve=in_curve, line_speed_kmh=line_speed,
                                fra_class_spectrum=spec.get("fra_class_spectrum", 4))
    frame = pd.DataFrame({"distance_m": pos, **measures.channels})
    thresholds = ride_thresholds(spec.get("ride_thresholds"))
    ride_ex: list[RideExceedance] = []
    for channel, column, axis in (("vertical", RIDE_COLUMNS["vertical"], 2), ("lateral", RIDE_COLUMNS["lateral"], 0)):
        at, values = [], []
        for analysed in pieces:
            piece, chainage = analysed.piece, analysed.chainage_m
            moving = np.asarray(piece.speed_mps, dtype=float) >= _MIN_RIDE_SPEED_MPS
            acc = ride_filter(np.asarray(piece.acc_mps2[:, axis], dtype=float), piece.fs_hz)
            where = np.asarray(piece.distance_m, dtype=float) if chainage is None or not referenced else chainage
            sign = -1.0 if (channel == "lateral" and referenced and direction == "down") else 1.0
            at.append(where[moving])
            values.append(sign * acc[moving])
        grid_values = ride_on_grid(np.concatenate(at), np.concatenate(values), pos) if at else np.full(pos.shape, np.nan)
        frame[column] = grid_values
        if pos.size:
            ride_ex.extend(find_ride_exceedances(pos, grid_values, thresholds, channel))
    ride_ex.sort(key=lambda e: (e.start_m, e.channel))
    return RunChannels(frame=frame, measures=measures, ride_exceedances=ride_ex, ride_thresholds=thresholds.to_dict())
