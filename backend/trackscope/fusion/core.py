"""Fusion of many runs' estimates of one line into one condition profile with its uncertainty.

Every run arrives as a :class:`RunEstimate`: its vertical and lateral profile on the line's
chainage grid in the up frame (down runs already mirrored by the pipeline: distance reversed,
lateral sign flipped), with a 1σ per point from :mod:`trackscope.fusion.error_model`.

The fused state is a set of per-grid-point sufficient statistics (:class:`FusionState`), so one
new run updates it without re-fusing everything: with ``w`` a run's weight at a point, the state
keeps ``Σw``, ``Σw x``, ``Σw x²``, ``Σw²``, ``Σw² σ²``, ``Σw σ`` and the number of runs.  From them:

* fused value ``x̂ = Σw x / Σw``;
* variance of its independent part ``Σw² σ² / (Σw)²`` (= ``1 / Σw`` for ``w = 1/σ²``), scaled by
  the local Birge ratio ``max(1, χ²/ν)`` when the runs scatter more than their σ say
  (``χ² = Σw x² − (Σw x)²/Σw``, smoothed over ±``birge_smooth_m``);
* plus a common part shared by all runs (``common_fraction`` of each run's variance, from the
  calibration): errors every run makes alike (e.g. the wheelbase-deconvolution gain at 6 m) do not
  average out, ``σ_common = common_fraction^½ · Σw σ / Σw``.

A run's weight is ``w = decay / (φ σ²)``: σ from the error model (speed, distance to a stretch end,
local signal), ``φ ≥ 1`` a per-run, per-channel inflation measured against the consensus of the
other runs (a run that scatters more than its σ claims is down-weighted), and ``decay`` an
optional exponential forgetting with the run's age.  A run whose disagreement with the others is
gross (correlation, gain, residual far off) is excluded with the reason (:func:`assess_run`).

Registration (:mod:`trackscope.fusion.registration`) puts every run into the consensus frame
before it is accumulated; the warp is stored with the run's record, so its contribution can be
removed again exactly (re-analysis, maintenance split).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Iterable, Sequence

import numpy as np

from trackscope.fusion.error_model import COMMON_FRACTION
from trackscope.fusion.registration import Warp, apply_warp, global_lag, register

__all__ = [
    "CHANNELS",
    "LineGrid",
    "RunEstimate",
    "RunRecord",
    "FusionOptions",
    "FusionState",
    "assess_run",
    "check_run",
    "add_run",
    "fuse_runs",
    "plain_mean",
]

CHANNELS = ("vertical", "lateral")


@dataclass(frozen=True)
class LineGrid:
    """The line's chainage grid: ``start_m + grid_m * arange(n)``.

    Attributes
    ----------
    start_m : float
        Chainage of the first point, m.
    n : int
        Number of points.
    grid_m : float
        Step, m (0.25 m, the spec's grid).
    """

    start_m: float
    n: int
    grid_m: float = 0.25

    @classmethod
    def from_range(cls, start_m: float, end_m: float, grid_m: float = 0.25) -> "LineGrid":
        """The grid covering ``[start_m, end_m]`` (start rounded down to a multiple of ``grid_m``)."""
        s = math.floor(start_m / grid_m) * grid_m
        return cls(float(s), int(math.floor((end_m - s) / grid_m + 1e-9)) + 1, float(grid_m))

    @property
    def chainage_m(self) -> np.ndarray:
        """All grid chainages, m, shape (n,)."""
        return self.start_m + self.grid_m * np.arange(self.n)

    def index(self, chainage_m) -> np.ndarray:
        """Nearest grid index of each chainage (not clipped)."""
        return np.rint((np.asarray(chainage_m, dtype=float) - self.start_m) / self.grid_m).astype(np.int64)


@dataclass
class RunEstimate:
    """One run's estimate on a slice ``[i0, i0 + m)`` of the line grid (up frame).

    Attributes
    ----------
    run_id : str
    i0 : int
        Grid index of the first column.
    values_mm : ndarray, shape (2, m)
        Vertical and lateral irregularity, mm (NaN = no estimate).
    sd_mm : ndarray, shape (2, m)
        1σ of each value from the error model, mm.
    speed_kmh : ndarray, shape (m,)
        Speed of the run at each point, km/h (NaN where unknown).
    time_days : float
        When the run was recorded, days since any fixed epoch (used for forgetting, maintenance
        epochs and trends).
    direction : str or None
        ``"up"`` / ``"down"``, informative (the values are already in the up frame).
    info : dict
        Free JSON-able details (vehicle, file name, placement ...).
    chainage_sd_m : float
        1σ of the run's placement on the chainage as the placement reports it, m (its median over
        the run); enters the fused profile's uncertainty through the consensus frame.
    """

    run_id: str
    i0: int
    values_mm: np.ndarray
    sd_mm: np.ndarray
    speed_kmh: np.ndarray
    time_days: float = 0.0
    direction: str | None = None
    info: dict = field(default_factory=dict)
    chainage_sd_m: float = 1.0

    def __post_init__(self) -> None:
        self.values_mm = np.atleast_2d(np.asarray(self.values_mm, dtype=float))
        self.sd_mm = np.atleast_2d(np.asarray(self.sd_mm, dtype=float))
        self.speed_kmh = np.asarray(self.speed_kmh, dtype=float)
        if self.values_mm.shape != self.sd_mm.shape or self.values_mm.shape[0] != len(CHANNELS):
            raise ValueError("values_mm and sd_mm must both have shape (2, m)")
        if self.speed_kmh.shape != (self.values_mm.shape[1],):
            raise ValueError("speed_kmh must have shape (m,)")
        bad = ~(np.isfinite(self.sd_mm) & (self.sd_mm > 0))
        self.values_mm = np.where(bad, np.nan, self.values_mm)

    @property
    def m(self) -> int:
        """Number of grid points of the slice."""
        return int(self.values_mm.shape[1])

    @classmethod
    def from_profile(cls, run_id: str, grid: LineGrid, chainage_m, vertical_mm, lateral_mm, vertical_sd_mm,
                     lateral_sd_mm, speed_kmh=None, *, time_days: float = 0.0, direction: str | None = None,
                     info: dict | None = None, chainage_sd_m: float = 1.0) -> "RunEstimate":
        """Snap a profile given on (a subset of) the line grid to a :class:`RunEstimate`.

        Parameters
        ----------
        run_id : str
        grid : LineGrid
        chainage_m : array_like, shape (k,)
            Chainage of each row, m; rows off the grid by more than a quarter step or outside
            the line are dropped.
        vertical_mm, lateral_mm, vertical_sd_mm, lateral_sd_mm, speed_kmh : array_like, shape (k,)
        time_days, direction, info, chainage_sd_m : see the class attributes.
        """
        c = np.asarray(chainage_m, dtype=float)
        idx = grid.index(c)
        ok = np.isfinite(c) & (np.abs(grid.start_m + idx * grid.grid_m - c) <= 0.25 * grid.grid_m) \
            & (idx >= 0) & (idx < grid.n)
        if not ok.any():
            raise ValueError(f"run {run_id}: no row lies on the line's grid")
        i0, i1 = int(idx[ok].min()), int(idx[ok].max()) + 1
        vals = np.full((2, i1 - i0), np.nan)
        sds = np.full((2, i1 - i0), np.nan)
        spd = np.full(i1 - i0, np.nan)
        j = idx[ok] - i0
        for k, (v, s) in enumerate(((vertical_mm, vertical_sd_mm), (lateral_mm, lateral_sd_mm))):
            vals[k, j] = np.asarray(v, dtype=float)[ok]
            sds[k, j] = np.asarray(s, dtype=float)[ok]
        if speed_kmh is not None:
            spd[j] = np.asarray(speed_kmh, dtype=float)[ok]
        return cls(run_id, i0, vals, sds, spd, float(time_days), direction, dict(info or {}), float(chainage_sd_m))


@dataclass
class FusionOptions:
    """Parameters of the fusion (defaults are the documented ones, docs/fusion.md).

    Attributes
    ----------
    register : bool
        Register every run to the consensus by its profile (otherwise: fuse as placed).
    global_search_m, max_shift_m, window_m, step_m, knot_m, bend_sigma_m, min_window_cc : float
        Registration settings (:func:`trackscope.fusion.registration.register`).
    iterations : int
        Batch fusion: passes of (register every run against the others, assess, re-fuse).
    min_cc : float
        A channel whose correlation with the consensus of the others is below this is excluded.
    gain_range : (float, float)
        A channel whose regression gain against the consensus lies outside is excluded.
    z_exclude : float
        A channel whose residual against the consensus is more than this many times its stated
        uncertainty (RMS of the normalised residual) is excluded.
    min_other_runs : int
        Robust checks need at least this many other runs at the median point of the run.
    birge_smooth_m : float
        Half-width of the smoothing of the local χ²/ν, m.
    common_fraction : dict
        Per channel, the share of a run's error variance that every run makes alike (from the
        calibration, :data:`trackscope.fusion.error_model.COMMON_FRACTION`).
    forgetting_days : float or None
        Exponential forgetting time constant of a run's weight, days (None: no forgetting).
    """

    register: bool = True
    global_search_m: float = 20.0
    max_shift_m: float = 4.0
    window_m: float = 200.0
    step_m: float = 100.0
    knot_m: float = 100.0
    bend_sigma_m: float = 0.02
    min_window_cc: float = 0.5
    iterations: int = 3
    min_cc: float = 0.5
    gain_range: tuple[float, float] = (0.67, 1.5)
    z_exclude: float = 3.0
    min_other_runs: int = 2
    birge_smooth_m: float = 25.0
    common_fraction: dict = field(default_factory=lambda: dict(COMMON_FRACTION))
    forgetting_days: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else (dict(v) if isinstance(v, dict) else v))
                for k, v in self.__dict__.items()}


@dataclass
class RunRecord:
    """What the fusion decided about one run (stored with the state).

    Attributes
    ----------
    run_id : str
    time_days : float
    i0, i1 : int
        Grid slice the run covers.
    warp : Warp
        Chainage correction applied (consensus frame -> run as placed).
    inflation : dict
        Per channel, the factor φ ≥ 1 on the run's variance (1 = as the error model says).
    included : dict
        Per channel, whether the channel contributes.
    reasons : list of str
        Why a channel was excluded or down-weighted, or why the run was not checked.
    stats : dict
        Per channel, the comparison with the consensus of the others: ``cc``, ``gain``, ``z_rms``,
        ``n``, ``rms_diff_mm``.
    weight_share : dict
        Per channel, the run's mean share of the total weight over the points it covers (as of the
        last :meth:`FusionState.update_weight_shares`, else when it was added).
    checked : bool
        False when too few other runs covered it for the robust checks.
    """

    run_id: str
    time_days: float
    i0: int
    i1: int
    warp: Warp = field(default_factory=Warp.identity)
    inflation: dict = field(default_factory=lambda: {ch: 1.0 for ch in CHANNELS})
    included: dict = field(default_factory=lambda: {ch: True for ch in CHANNELS})
    reasons: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)
    weight_share: dict = field(default_factory=dict)
    checked: bool = False
    direction: str | None = None

    @property
    def excluded(self) -> bool:
        """True when no channel of the run contributes."""
        return not any(self.included.values())

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (the summary's per-run entry)."""
        return {
            "run_id": self.run_id,
            "time_days": self.time_days,
            "direction": self.direction,
            "included": dict(self.included),
            "excluded": self.excluded,
            "inflation": {k: round(float(v), 4) for k, v in self.inflation.items()},
            "weight_share": {k: round(float(v), 4) for k, v in self.weight_share.items()},
            "reasons": list(self.reasons),
            "checked": self.checked,
            "stats": {ch: {k: (None if v is None or (isinstance(v, float) and not math.isfinite(v)) else
                               (round(v, 4) if isinstance(v, float) else v)) for k, v in st.items()}
                      for ch, st in self.stats.items()},
            "warp": self.warp.to_dict(),
        }


_ACC = ("sw", "swx", "swxx", "sww", "swwv", "sws", "sd", "swc", "swwc")


class FusionState:
    """Sufficient statistics of the fused condition of one line (incremental).

    Parameters
    ----------
    grid : LineGrid
    options : FusionOptions, optional
    """

    def __init__(self, grid: LineGrid, options: FusionOptions | None = None):
        self.grid = grid
        self.options = options or FusionOptions()
        n = grid.n
        self.acc = {ch: {k: np.zeros(n) for k in _ACC} for ch in CHANNELS}
        self.count = {ch: np.zeros(n, dtype=np.int32) for ch in CHANNELS}
        self.speed_w = np.zeros(n)
        self.speed_wv = np.zeros(n)
        #: runs recorded before this time (days) do not contribute at the point (maintenance)
        self.epoch_days = np.full(n, -np.inf)
        #: sum and number of the included runs' warps per point: the consensus frame's offset from the
        #: runs' mean placement (0 after a batch fusion re-centres the warps; it drifts with increments)
        self.frame_w = np.zeros(n)
        self.frame_n = np.zeros(n)
        self.t_ref_days: float | None = None
        self.records: dict[str, RunRecord] = {}
        # warped (registered) arrays of the last few runs: one update uses them several times
        self._warped: dict[str, tuple] = {}

    # -- weights -----------------------------------------------------------------------------
    def _decay(self, time_days: float) -> float:
        tau = self.options.forgetting_days
        if tau is None or self.t_ref_days is None:
            return 1.0
        return math.exp(-(self.t_ref_days - time_days) / tau)

    def _advance(self, time_days: float) -> None:
        """Move the forgetting reference to a later run's time (scales the accumulators)."""
        if self.t_ref_days is None:
            self.t_ref_days = float(time_days)
            return
        if self.options.forgetting_days is not None and time_days > self.t_ref_days:
            f = math.exp(-(time_days - self.t_ref_days) / self.options.forgetting_days)
            for ch in CHANNELS:
                a = self.acc[ch]
                for k in ("sw", "swx", "swxx", "sws", "sd", "swc"):
                    a[k] *= f
                for k in ("sww", "swwv", "swwc"):
                    a[k] *= f * f
            self.speed_w *= f
            self.speed_wv *= f
        self.t_ref_days = max(self.t_ref_days, float(time_days))

    def contribution(self, run: RunEstimate, record: RunRecord) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The run's registered values, σ and weights on its slice, per channel.

        Returns
        -------
        dict
            ``{channel: (x_mm, sd_mm, w)}``, arrays of shape (m,); ``w`` is 0 where the run does
            not contribute (no value, before the point's maintenance epoch, channel excluded).
        """
        x, s = self.registered(run, record.warp)
        after = run.time_days >= self.epoch_days[run.i0:run.i0 + run.m]
        d = self._decay(run.time_days)
        out = {}
        for k, ch in enumerate(CHANNELS):
            ok = np.isfinite(x[k]) & np.isfinite(s[k]) & (s[k] > 0) & after & bool(record.included.get(ch, True))
            w = np.where(ok, d / (record.inflation.get(ch, 1.0) * np.where(ok, s[k], 1.0) ** 2), 0.0)
            out[ch] = (np.where(ok, x[k], 0.0), np.where(ok, s[k], 0.0), w)
        return out

    def registered(self, run: RunEstimate, warp: Warp) -> tuple[np.ndarray, np.ndarray]:
        """The run's values and σ resampled into the consensus frame (cached for the last runs)."""
        if not self.options.register:
            return run.values_mm, run.sd_mm
        hit = self._warped.get(run.run_id)
        if hit is not None and hit[0] is warp and hit[3] is run:
            return hit[1], hit[2]
        g = self.grid
        c0 = g.start_m + run.i0 * g.grid_m
        x = apply_warp(run.values_mm, c0, g.grid_m, warp)
        s = apply_warp(run.sd_mm, c0, g.grid_m, warp, linear=True)
        if len(self._warped) >= 4:
            self._warped.pop(next(iter(self._warped)))
        self._warped[run.run_id] = (warp, x, s, run)
        return x, s

    def _accumulate(self, run: RunEstimate, record: RunRecord, sign: float) -> None:
        sl = slice(run.i0, run.i0 + run.m)
        contrib = self.contribution(run, record)
        d = self._decay(run.time_days)
        for ch, (x, s, w) in contrib.items():
            a = self.acc[ch]
            a["sw"][sl] += sign * w
            a["swx"][sl] += sign * w * x
            a["swxx"][sl] += sign * w * x * x
            a["sww"][sl] += sign * w * w
            a["swwv"][sl] += sign * w * w * s * s
            a["sws"][sl] += sign * w * s
            a["sd"][sl] += sign * np.where(w > 0, d, 0.0)
            a["swc"][sl] += sign * w * run.chainage_sd_m
            a["swwc"][sl] += sign * w * w * run.chainage_sd_m**2
            self.count[ch][sl] += (sign * (w > 0)).astype(np.int32)
        w_v = contrib["vertical"][2]
        spd = np.where(np.isfinite(run.speed_kmh) & (w_v > 0), run.speed_kmh, 0.0)
        w_s = np.where(spd > 0, w_v, 0.0)
        self.speed_w[sl] += sign * w_s
        self.speed_wv[sl] += sign * w_s * spd
        if not record.excluded:
            covered = (contrib["vertical"][2] > 0) | (contrib["lateral"][2] > 0)
            c = self.grid.start_m + self.grid.grid_m * (run.i0 + np.arange(run.m))
            self.frame_w[sl] += sign * np.where(covered, record.warp.at(c), 0.0)
            self.frame_n[sl] += sign * covered
        for ch in CHANNELS:  # exact zeros where the last run left (no round-off residue)
            empty = self.count[ch][sl] <= 0
            if empty.any():
                for k in _ACC:
                    self.acc[ch][k][sl][empty] = 0.0

    def add(self, run: RunEstimate, record: RunRecord) -> None:
        """Accumulate a run with the registration and weights of ``record``."""
        if run.run_id in self.records:
            raise ValueError(f"run {run.run_id} is already in the fused state")
        self._advance(run.time_days)
        self._accumulate(run, record, +1.0)
        record.weight_share = self._weight_share(run, record)
        self.records[run.run_id] = record

    def remove(self, run: RunEstimate) -> RunRecord:
        """Take a run's contribution out again (the same values the run was added with)."""
        record = self.records.pop(run.run_id)
        self._accumulate(run, record, -1.0)
        return record

    def update_weight_shares(self, runs: Iterable[RunEstimate]) -> None:
        """Recompute every given run's mean weight share against the current state (a run's share
        is otherwise the one it had when it was added)."""
        for r in runs:
            rec = self.records.get(r.run_id)
            if rec is not None:
                rec.weight_share = self._weight_share(r, rec)

    def _weight_share(self, run: RunEstimate, record: RunRecord) -> dict[str, float]:
        contrib = self.contribution(run, record)
        out = {}
        sl = slice(run.i0, run.i0 + run.m)
        for ch, (_x, _s, w) in contrib.items():
            tot = self.acc[ch]["sw"][sl]
            ok = (w > 0) & (tot > 0)
            out[ch] = float(np.mean(w[ok] / tot[ok])) if ok.any() else 0.0
        return out

    # -- the fused condition -----------------------------------------------------------------
    def consensus(self, channel: str, sl: slice | None = None, exclude: tuple[RunEstimate, RunRecord] | None = None,
                  *, birge: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fused value, its 1σ and the number of contributing runs.

        Parameters
        ----------
        channel : {"vertical", "lateral"}
        sl : slice, optional
            Part of the grid (default all).
        exclude : (RunEstimate, RunRecord), optional
            Leave this run out (the consensus of the others).
        birge : bool
            Scale the independent variance by the local Birge ratio.

        Returns
        -------
        mean_mm, sd_mm : ndarray
            NaN where no run contributes; ``sd_mm`` includes the part common to all runs.
        n_runs : ndarray of int
        sd_independent_mm : ndarray
            The part of ``sd_mm`` that differs between runs (what a difference between a run and
            the consensus carries: the common part cancels in it).
        """
        sl = sl or slice(0, self.grid.n)
        if exclude is None:
            a = {k: v[sl] for k, v in self.acc[channel].items()}
            cnt = self.count[channel][sl].astype(float)
        else:
            a = {k: v[sl].copy() for k, v in self.acc[channel].items()}
            cnt = self.count[channel][sl].astype(float)
        if exclude is not None:
            run, rec = exclude
            x, s, w = self.contribution(run, rec)[channel]
            d = self._decay(run.time_days)
            lo = max(run.i0, sl.start or 0)
            hi = min(run.i0 + run.m, sl.stop if sl.stop is not None else self.grid.n)
            if hi > lo:
                js = slice(lo - run.i0, hi - run.i0)
                jt = slice(lo - (sl.start or 0), hi - (sl.start or 0))
                a["sw"][jt] -= w[js]
                a["swx"][jt] -= w[js] * x[js]
                a["swxx"][jt] -= w[js] * x[js] ** 2
                a["sww"][jt] -= w[js] ** 2
                a["swwv"][jt] -= w[js] ** 2 * s[js] ** 2
                a["sws"][jt] -= w[js] * s[js]
                a["sd"][jt] -= np.where(w[js] > 0, d, 0.0)
                a["swc"][jt] -= w[js] * run.chainage_sd_m
                a["swwc"][jt] -= w[js] ** 2 * run.chainage_sd_m**2
                cnt[jt] -= w[js] > 0
        return self._finish(a, cnt, birge, channel)

    def consensus_mean(self, channel: str, sl: slice | None = None,
                       exclude: tuple[RunEstimate, RunRecord] | None = None) -> np.ndarray:
        """The fused value alone (NaN where no run contributes); cheaper than :meth:`consensus`."""
        sl = sl or slice(0, self.grid.n)
        sw = self.acc[channel]["sw"][sl]
        swx = self.acc[channel]["swx"][sl]
        cnt = self.count[channel][sl]
        if exclude is not None:
            run, rec = exclude
            x, _s, w = self.contribution(run, rec)[channel]
            lo, hi = max(run.i0, sl.start), min(run.i0 + run.m, sl.stop)
            sw, swx, cnt = sw.copy(), swx.copy(), cnt.copy()
            if hi > lo:
                js, jt = slice(lo - run.i0, hi - run.i0), slice(lo - sl.start, hi - sl.start)
                sw[jt] -= w[js]
                swx[jt] -= w[js] * x[js]
                cnt[jt] -= w[js] > 0
        ok = (cnt > 0) & (sw > 0)
        return np.where(ok, swx / np.where(ok, sw, 1.0), np.nan)

    def _finish(self, a, cnt, birge: bool, channel: str):
        rho = float(self.options.common_fraction.get(channel, 0.0))
        sw = a["sw"]
        ok = (cnt > 0.5) & (sw > 0)
        safe = np.where(ok, sw, 1.0)
        mean = np.where(ok, a["swx"] / safe, np.nan)
        var_ind = (1.0 - rho) * np.where(ok, a["swwv"] / safe**2, np.nan)
        if birge:
            var_ind = var_ind * self._birge(a, cnt, ok, rho)
        sig_bar = np.where(ok, a["sws"] / safe, np.nan)
        var = var_ind + rho * sig_bar**2
        return mean, np.sqrt(var), np.where(ok, cnt, 0).astype(np.int32), np.sqrt(var_ind)

    def _birge(self, a, cnt, ok, rho: float = 0.0) -> np.ndarray:
        """Local max(1, χ²/ν), smoothed over ±birge_smooth_m (1 where fewer than two runs)."""
        sw = np.where(ok, a["sw"], 1.0)
        chi2 = np.where(ok & (cnt > 1.5), np.maximum(a["swxx"] - a["swx"] ** 2 / sw, 0.0), 0.0)
        if self.options.forgetting_days is None:
            dof = np.where(ok & (cnt > 1.5), cnt - 1.0, 0.0)
        else:
            n_eff = np.where(ok, a["sw"] ** 2 / np.where(a["sww"] > 0, a["sww"], 1.0), 1.0)
            dof = np.where(ok & (cnt > 1.5), a["sd"] * (1.0 - 1.0 / np.maximum(n_eff, 1.0)), 0.0)
        h = max(int(round(self.options.birge_smooth_m / self.grid.grid_m)), 0)
        if h > 0:
            cs_c = np.concatenate([[0.0], np.cumsum(chi2)])
            cs_d = np.concatenate([[0.0], np.cumsum(dof)])
            n = chi2.size
            lo = np.clip(np.arange(n) - h, 0, n)
            hi = np.clip(np.arange(n) + h + 1, 0, n)
            chi2 = cs_c[hi] - cs_c[lo]
            dof = cs_d[hi] - cs_d[lo]
        # the scatter between runs shows their independent part only: (1 - rho) of each variance
        ratio = np.where(dof > 0.5, chi2 / ((1.0 - rho) * np.where(dof > 0.5, dof, 1.0)), 1.0)
        return np.maximum(ratio, 1.0)

    def speed_kmh(self, sl: slice | None = None) -> np.ndarray:
        """Weighted mean speed of the contributing runs (vertical weights), km/h; NaN where none."""
        sl = sl or slice(0, self.grid.n)
        w = self.speed_w[sl]
        return np.where(w > 0, self.speed_wv[sl] / np.where(w > 0, w, 1.0), np.nan)

    def frame_offset_m(self, sl: slice | None = None) -> np.ndarray:
        """Mean warp of the contributing runs, m: the consensus feature at ``c`` lies on average at
        ``c + offset`` in the runs as placed, so the runs' mean placement puts it there.  The fused
        output (:func:`trackscope.fusion.condition.fused_arrays`) is resampled by it."""
        sl = sl or slice(0, self.grid.n)
        n = self.frame_n[sl]
        return np.where(n > 0.5, self.frame_w[sl] / np.where(n > 0.5, n, 1.0), 0.0)

    def frame_sd_m(self, channel: str = "vertical", sl: slice | None = None) -> np.ndarray:
        """1σ of the consensus frame's chainage, m (NaN where no run contributes).

        The consensus frame is the weighted mean placement of the runs.  Its error has a part
        common to all runs over the same track (:data:`~trackscope.fusion.error_model.PLACEMENT_COMMON`:
        the curvature anchors are biased by the track's own long-wavelength alignment, the same for
        every run) and an independent part; the placements' own σ is scaled to their measured error
        (:data:`~trackscope.fusion.error_model.PLACEMENT_SCALE`).
        """
        from trackscope.fusion.error_model import PLACEMENT_COMMON, PLACEMENT_SCALE

        sl = sl or slice(0, self.grid.n)
        a = self.acc[channel]
        sw = a["sw"][sl]
        ok = sw > 0
        safe = np.where(ok, sw, 1.0)
        common = PLACEMENT_COMMON * (a["swc"][sl] / safe) ** 2
        indep = (1.0 - PLACEMENT_COMMON) * a["swwc"][sl] / safe**2
        return np.where(ok, PLACEMENT_SCALE * np.sqrt(common + indep), np.nan)

    def reset_range(self, start_m: float, end_m: float, since_days: float,
                    runs: Iterable[RunEstimate] = ()) -> None:
        """A maintenance event: runs before ``since_days`` no longer count in ``[start_m, end_m)``.

        The contributions of the ``runs`` given (those in the state that cover the range) are
        removed and added back, so that only their parts after the event remain; without them the
        range is simply cleared.
        """
        g = self.grid
        a = max(int(math.ceil((start_m - g.start_m) / g.grid_m - 1e-9)), 0)
        b = min(int(math.ceil((end_m - g.start_m) / g.grid_m - 1e-9)), g.n)
        runs = [r for r in runs if r.run_id in self.records and r.i0 < b and r.i0 + r.m > a]
        recs = [self.remove(r) for r in runs]
        self.epoch_days[a:b] = np.maximum(self.epoch_days[a:b], float(since_days))
        if not runs:
            for ch in CHANNELS:
                for k in _ACC:
                    self.acc[ch][k][a:b] = 0.0
                self.count[ch][a:b] = 0
            self.speed_w[a:b] = 0.0
            self.speed_wv[a:b] = 0.0
            self.frame_w[a:b] = 0.0
            self.frame_n[a:b] = 0.0
        for r, rec in zip(runs, recs):
            self._accumulate(r, rec, +1.0)
            self.records[r.run_id] = rec

    # -- persistence -------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every accumulator as a named array (for ``numpy.savez`` / a database blob)."""
        out = {f"{ch}_{k}": v for ch in CHANNELS for k, v in self.acc[ch].items()}
        out |= {f"{ch}_count": self.count[ch] for ch in CHANNELS}
        out |= {"speed_w": self.speed_w, "speed_wv": self.speed_wv, "epoch_days": self.epoch_days,
                "frame_w": self.frame_w, "frame_n": self.frame_n}
        out["meta"] = np.array([self.grid.start_m, self.grid.n, self.grid.grid_m,
                                np.nan if self.t_ref_days is None else self.t_ref_days])
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], options: FusionOptions | None = None,
                    records: dict[str, RunRecord] | None = None) -> "FusionState":
        """Rebuild a state saved with :meth:`to_arrays` (records are stored separately)."""
        meta = np.asarray(arrays["meta"], dtype=float)
        st = cls(LineGrid(float(meta[0]), int(meta[1]), float(meta[2])), options)
        for ch in CHANNELS:
            for k in _ACC:
                st.acc[ch][k] = np.array(arrays[f"{ch}_{k}"], dtype=float)
            st.count[ch] = np.array(arrays[f"{ch}_count"], dtype=np.int32)
        st.speed_w = np.array(arrays["speed_w"], dtype=float)
        st.speed_wv = np.array(arrays["speed_wv"], dtype=float)
        st.epoch_days = np.array(arrays["epoch_days"], dtype=float)
        st.frame_w = np.array(arrays.get("frame_w", np.zeros(st.grid.n)), dtype=float)
        st.frame_n = np.array(arrays.get("frame_n", np.zeros(st.grid.n)), dtype=float)
        st.t_ref_days = None if not np.isfinite(meta[3]) else float(meta[3])
        st.records = dict(records or {})
        return st


# ----------------------------------------------------------------------------------------------
# robust checks
# ----------------------------------------------------------------------------------------------
def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    # plain sums, not BLAS dot: a threaded ddot spins on the loaded shared machine
    den = math.sqrt(float(np.sum(a * a) * np.sum(b * b)))
    return float(np.sum(a * b) / den) if den > 0 else float("nan")


def _reversed_match(run: RunEstimate, ref: np.ndarray, sl: slice, grid_m: float) -> float:
    """Correlation of the run mirrored in chainage (and lateral sign) with the reference."""
    x = run.values_mm[:, ::-1].copy()
    x[1] = -x[1]
    y = ref[:, sl]
    return global_lag(x, y, grid_m, 30.0)[1]


def assess_run(state: FusionState, run: RunEstimate, record: RunRecord,
               reference: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None) -> RunRecord:
    """Compare a (registered) run with the consensus of the others and decide its weight.

    Per channel: correlation ``cc`` and regression gain with the consensus, and the RMS of the
    normalised residual ``z = (x − x̂₋ᵢ) / √(σ² + σ̂₋ᵢ²)`` (winsorised at 5).  The channel is
    excluded when ``cc < min_cc``, the gain is outside ``gain_range`` or ``z_rms > z_exclude``;
    otherwise its variance is inflated by ``φ = max(1, z_rms²)``.  A run that matches only when
    mirrored in chainage, or whose lateral channel is anti-correlated while the vertical agrees,
    gets that diagnosis as its reason.  Runs covered by fewer than ``min_other_runs`` other runs
    are not checked.

    Parameters
    ----------
    state : FusionState
        The state; if it contains the run, the run is left out of the consensus.
    run : RunEstimate
    record : RunRecord
        Carries the warp to use; its ``inflation``/``included``/``reasons``/``stats`` are replaced.
    reference : dict, optional
        ``{channel: (value_mm, sd_independent_mm, n_runs)}`` on the whole grid to compare with
        instead of the state's consensus of the others (the batch's robust first pass uses the
        point-wise median of all runs).

    Returns
    -------
    RunRecord
        A new record with the decisions.
    """
    opts = state.options
    sl = slice(run.i0, run.i0 + run.m)
    base = replace(record, inflation={ch: 1.0 for ch in CHANNELS}, included={ch: True for ch in CHANNELS},
                   reasons=[], stats={}, checked=False)
    exclude = (run, state.records[run.run_id]) if run.run_id in state.records else None
    refs, sds, cnts = {}, {}, {}
    for ch in CHANNELS:
        if reference is not None:
            refs[ch], sds[ch], cnts[ch] = (a[sl] for a in reference[ch])
            continue
        # the others' stated σ, not scaled by their scatter: other bad runs inflate that scatter
        refs[ch], _sd, cnts[ch], sds[ch] = state.consensus(ch, sl, exclude, birge=False)
    probe = replace(base)
    contrib = state.contribution(run, probe)
    stats: dict[str, dict[str, Any]] = {}
    n_other = {}
    for k, ch in enumerate(CHANNELS):
        x, s, w = contrib[ch]
        m = (w > 0) & np.isfinite(refs[ch]) & (cnts[ch] >= 1)
        n_other[ch] = float(np.median(cnts[ch][w > 0])) if (w > 0).any() else 0.0
        if m.sum() < 64:
            stats[ch] = {"cc": None, "gain": None, "z_rms": None, "n": int(m.sum()), "rms_diff_mm": None}
            continue
        xr, yr = x[m], refs[ch][m]
        rho = float(opts.common_fraction.get(ch, 0.0))
        # the error common to all runs cancels in the difference
        z = (xr - yr) / np.sqrt((1.0 - rho) * s[m] ** 2 + sds[ch][m] ** 2)
        var_y = float(np.var(yr))
        gain = float(np.cov(xr, yr, bias=True)[0, 1] / var_y) if var_y > 0 else float("nan")
        stats[ch] = {"cc": _corr(xr, yr), "gain": gain, "z_rms": float(np.sqrt(np.mean(np.minimum(z * z, 25.0)))),
                     "n": int(m.sum()), "rms_diff_mm": float(np.sqrt(np.mean((xr - yr) ** 2)))}
    base.stats = stats
    if min(n_other.values()) < opts.min_other_runs:
        base.reasons.append(f"not checked: fewer than {opts.min_other_runs} other runs cover it")
        return base
    base.checked = True
    ccs = {ch: stats[ch]["cc"] for ch in CHANNELS}
    if ccs["vertical"] is not None and ccs["lateral"] is not None and ccs["vertical"] > opts.min_cc \
            and ccs["lateral"] < -opts.min_cc:
        base.included["lateral"] = False
        base.reasons.append(f"lateral anti-correlated with the consensus (CC {ccs['lateral']:.2f}) while the "
                            f"vertical agrees (CC {ccs['vertical']:.2f}): lateral sign or direction wrong")
    bad_cc = [ch for ch in CHANNELS if ccs[ch] is not None and ccs[ch] < opts.min_cc and base.included[ch]]
    if len(bad_cc) == len(CHANNELS):
        ref_arr = np.vstack([refs[ch] for ch in CHANNELS])
        full = np.full((2, state.grid.n), np.nan)
        full[:, sl] = ref_arr
        cc_rev = _reversed_match(run, full, sl, state.grid.grid_m)
        cc_txt = ", ".join(f"{ch} CC {ccs[ch]:.2f}" for ch in CHANNELS)
        if np.isfinite(cc_rev) and cc_rev > max(opts.min_cc, max(ccs.values()) + 0.3):
            base.reasons.append(f"matches the consensus only when reversed in chainage (CC {cc_rev:.2f}; as "
                                f"placed {cc_txt}): direction metadata or placement reversed")
        else:
            base.reasons.append(f"does not match the consensus ({cc_txt}): wrong line, wrong chainage or a "
                                f"failed estimate")
        for ch in CHANNELS:
            base.included[ch] = False
        return base
    for ch in CHANNELS:
        st = stats[ch]
        if not base.included[ch] or st["cc"] is None:
            continue
        if st["cc"] < opts.min_cc:
            base.included[ch] = False
            base.reasons.append(f"{ch}: does not match the consensus (CC {st['cc']:.2f})")
            continue
        lo, hi = opts.gain_range
        if not (lo <= st["gain"] <= hi):
            base.included[ch] = False
            base.reasons.append(f"{ch}: gain {st['gain']:.2f} against the consensus (allowed {lo:g}-{hi:g}): "
                                f"wrong vehicle parameters or sensor scale?")
            continue
        if st["z_rms"] > opts.z_exclude:
            base.included[ch] = False
            base.reasons.append(f"{ch}: residual {st['z_rms']:.1f}x its stated uncertainty against the consensus "
                                f"(limit {opts.z_exclude:g}x): loose device, wrong vehicle or a poor estimate")
            continue
        phi = max(1.0, st["z_rms"] ** 2)
        base.inflation[ch] = phi
        if phi > 1.5:
            base.reasons.append(f"{ch}: down-weighted x{1 / phi:.2f}: residual {st['z_rms']:.2f}x its stated "
                                f"uncertainty")
    return base


# ----------------------------------------------------------------------------------------------
# registration against the state
# ----------------------------------------------------------------------------------------------
def _register_to(state: FusionState, run: RunEstimate, exclude: tuple[RunEstimate, RunRecord] | None) -> Warp:
    opts = state.options
    g = state.grid
    pad = int(math.ceil((opts.global_search_m + opts.max_shift_m + opts.window_m) / g.grid_m))
    lo = max(run.i0 - pad, 0)
    hi = min(run.i0 + run.m + pad, g.n)
    sl = slice(lo, hi)
    ref = np.vstack([state.consensus_mean(ch, sl, exclude) for ch in CHANNELS])
    x = np.full((2, hi - lo), np.nan)
    x[:, run.i0 - lo:run.i0 - lo + run.m] = run.values_mm
    if not np.isfinite(ref).any():
        return Warp.identity()
    return register(x, ref, g.start_m + lo * g.grid_m, g.grid_m, global_search_m=opts.global_search_m,
                    max_shift_m=opts.max_shift_m, window_m=opts.window_m, step_m=opts.step_m,
                    knot_m=opts.knot_m, min_cc=opts.min_window_cc, bend_sigma_m=opts.bend_sigma_m)


def check_run(state: FusionState, run: RunEstimate, *, warp: Warp | None = None, assess: bool = True) -> RunRecord:
    """Register a run to the fused state and check it against it, without adding it.

    Parameters
    ----------
    state : FusionState
    run : RunEstimate
    warp : Warp, optional
        Use this registration instead of registering against the state.
    assess : bool
        Run the robust checks (:func:`assess_run`).

    Returns
    -------
    RunRecord
    """
    record = RunRecord(run.run_id, run.time_days, run.i0, run.i0 + run.m, direction=run.direction)
    if warp is not None:
        record.warp = warp
    elif state.options.register and any(c.any() for c in state.count.values()):
        exclude = (run, state.records[run.run_id]) if run.run_id in state.records else None
        record.warp = _register_to(state, run, exclude)
    if assess:
        record = assess_run(state, run, record)
    return record


def add_run(state: FusionState, run: RunEstimate, *, warp: Warp | None = None, record: RunRecord | None = None,
            assess: bool = True) -> RunRecord:
    """Incremental update: register one new run to the fused state, check it, accumulate it.

    Parameters
    ----------
    state : FusionState
        Updated in place.
    run : RunEstimate
    warp : Warp, optional
        Use this registration instead of registering against the state.
    record : RunRecord, optional
        Use these decisions as they are (no registration, no checks): exactly what a batch
        fusion decided, e.g. when a state is rebuilt.
    assess : bool
        Run the robust checks (:func:`assess_run`) against the current state.

    Returns
    -------
    RunRecord
        The decisions, also stored in ``state.records``.
    """
    if record is None:
        record = check_run(state, run, warp=warp, assess=assess)
    state.add(run, record)
    return record


def _mean_warp(records: Sequence[RunRecord], grid: LineGrid, knot_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean warp of the included runs on a common knot grid (the consensus frame's drift)."""
    knots = grid.start_m + np.arange(0.0, grid.n * grid.grid_m + knot_m, knot_m)
    tot = np.zeros(knots.size)
    cnt = np.zeros(knots.size)
    for rec in records:
        if rec.excluded:
            continue
        lo = grid.start_m + rec.i0 * grid.grid_m
        hi = grid.start_m + (rec.i1 - 1) * grid.grid_m
        m = (knots >= lo - knot_m) & (knots <= hi + knot_m)
        tot[m] += rec.warp.at(knots[m])
        cnt[m] += 1
    mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), 0.0)
    return knots, mean


def fuse_runs(runs: Sequence[RunEstimate], grid: LineGrid, options: FusionOptions | None = None, *,
              events: Sequence[dict] = ()) -> FusionState:
    """Batch fusion of many runs (robust, registered, weighted).

    1. Initial reference: the run with the smallest median σ among the longest ones.
    2. Every run is registered to it and accumulated (no checks).
    3. ``options.iterations`` passes: every run is registered to the consensus of the others,
       checked (:func:`assess_run`), the warps are re-centred so that the consensus frame stays
       at the mean placement of the included runs, and the state is rebuilt.

    Parameters
    ----------
    runs : sequence of RunEstimate
    grid : LineGrid
    options : FusionOptions, optional
    events : sequence of dict
        Maintenance events ``{"start_m", "end_m", "time_days"}``: in ``[start_m, end_m)`` only runs
        recorded at or after the latest event count.

    Returns
    -------
    FusionState
    """
    opts = options or FusionOptions()
    runs = list(runs)
    if len({r.run_id for r in runs}) != len(runs):
        raise ValueError("run ids must be unique")
    state = FusionState(grid, opts)
    for ev in events:
        _apply_event_epoch(state, ev)
    if not runs:
        return state
    if opts.forgetting_days is not None:
        state.t_ref_days = max(r.time_days for r in runs)
    # 1-2: bootstrap against the best run
    lengths = np.array([np.isfinite(r.values_mm[0]).sum() for r in runs])
    med_sd = np.array([np.nanmedian(r.sd_mm[0]) if np.isfinite(r.sd_mm[0]).any() else np.inf for r in runs])
    long_enough = lengths >= 0.5 * lengths.max()
    first = int(np.argmin(np.where(long_enough, med_sd, np.inf)))
    boot = FusionState(grid, opts)
    boot.epoch_days = state.epoch_days.copy()
    boot.t_ref_days = state.t_ref_days
    records = {}
    for k in [first] + [k for k in range(len(runs)) if k != first]:
        r = runs[k]
        rec = RunRecord(r.run_id, r.time_days, r.i0, r.i0 + r.m, direction=r.direction)
        if opts.register and k != first:
            rec.warp = _register_to(boot, r, None)
        records[r.run_id] = rec
        if k == first:
            boot.add(r, rec)
    state = _rebuild(grid, opts, runs, records, state.epoch_days)
    # 2b: robust first checks against the point-wise median of all registered runs: with several
    # bad runs the weighted mean of the others would carry them (and could make good runs look bad)
    med = _median_reference(state, runs, records)
    records = {r.run_id: assess_run(state, r, records[r.run_id], reference=med) for r in runs}
    state = _rebuild(grid, opts, runs, records, state.epoch_days)
    # 3: leave-one-out registration and checks
    for _ in range(max(opts.iterations, 0)):
        new = {}
        for r in runs:
            rec = records[r.run_id]
            excl = (r, state.records[r.run_id])
            rec2 = replace(rec)
            if opts.register:
                rec2.warp = _register_to(state, r, excl)
            new[r.run_id] = assess_run(state, r, rec2)
        if opts.register:
            knots, mean = _mean_warp(list(new.values()), grid, opts.knot_m)
            for rec in new.values():
                kn = rec.warp.knots_m
                rec.warp = replace(rec.warp, shift_m=rec.warp.shift_m - np.interp(kn, knots, mean))
        records = new
        state = _rebuild(grid, opts, runs, records, state.epoch_days)
    state.update_weight_shares(runs)
    return state


def _median_reference(state: FusionState, runs: Sequence[RunEstimate], records: dict[str, RunRecord],
                      block: int = 20000) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Point-wise median of the registered runs (per channel), its σ and the number of runs.

    σ of a median of N values with σ_i: ≈ 1.2533 / √(Σ 1/σ_i²) (Gaussian efficiency of the
    median); only the independent part counts (the comparison cancels the common one).  Computed
    in blocks of the grid so memory stays O(N · block).
    """
    g = state.grid
    out = {}
    regs = [state.registered(r, records[r.run_id].warp) for r in runs]
    for k, ch in enumerate(CHANNELS):
        rho = float(state.options.common_fraction.get(ch, 0.0))
        med = np.full(g.n, np.nan)
        sd = np.full(g.n, np.nan)
        cnt = np.zeros(g.n, dtype=np.int32)
        for a in range(0, g.n, block):
            b = min(a + block, g.n)
            stack = np.full((len(runs), b - a), np.nan, dtype=np.float32)
            inv = np.zeros(b - a)
            for j, (r, (x, s)) in enumerate(zip(runs, regs)):
                lo, hi = max(a, r.i0), min(b, r.i0 + r.m)
                if hi <= lo:
                    continue
                xs = x[k, lo - r.i0:hi - r.i0]
                ss = s[k, lo - r.i0:hi - r.i0]
                ok = np.isfinite(xs) & np.isfinite(ss) & (ss > 0) & (r.time_days >= state.epoch_days[lo:hi])
                stack[j, lo - a:hi - a] = np.where(ok, xs, np.nan)
                inv[lo - a:hi - a] += np.where(ok, 1.0 / np.where(ok, ss, 1.0) ** 2, 0.0)
            c = np.sum(np.isfinite(stack), axis=0)
            with np.errstate(all="ignore"):
                med[a:b] = np.where(c > 0, np.nanmedian(np.where(c > 0, stack, 0.0), axis=0), np.nan)
                sd[a:b] = np.where(inv > 0, 1.2533 * np.sqrt((1.0 - rho) / np.where(inv > 0, inv, 1.0)), np.nan)
            cnt[a:b] = c
        out[ch] = (med, sd, cnt)
    return out


def _rebuild(grid, opts, runs, records, epoch_days) -> FusionState:
    st = FusionState(grid, opts)
    st.epoch_days = epoch_days.copy()
    if opts.forgetting_days is not None and runs:
        st.t_ref_days = max(r.time_days for r in runs)
    for r in sorted(runs, key=lambda r: r.time_days):
        st.add(r, records[r.run_id])
    return st


def _apply_event_epoch(state: FusionState, ev: dict) -> None:
    g = state.grid
    a = max(int(math.ceil((float(ev["start_m"]) - g.start_m) / g.grid_m - 1e-9)), 0)
    b = min(int(math.ceil((float(ev["end_m"]) - g.start_m) / g.grid_m - 1e-9)), g.n)
    state.epoch_days[a:b] = np.maximum(state.epoch_days[a:b], float(ev["time_days"]))


# ----------------------------------------------------------------------------------------------
# the honest baseline
# ----------------------------------------------------------------------------------------------
def plain_mean(runs: Sequence[RunEstimate], grid: LineGrid, *, search_m: float = 5.0, iterations: int = 2
               ) -> tuple[np.ndarray, list[float]]:
    """Baseline: each run shifted by one cross-correlation lag against the mean of the others, then
    the equal-weight mean (no warp, no weights, no checks).

    Parameters
    ----------
    runs : sequence of RunEstimate
    grid : LineGrid
    search_m : float
        Lag search range, m.
    iterations : int
        Passes of (lag against the leave-one-out mean, re-average).

    Returns
    -------
    mean_mm : ndarray, shape (2, n)
        Vertical and lateral plain mean on the line grid (NaN where no run).
    lags_m : list of float
        The constant lag applied to each run, m.
    """
    g = grid
    n = g.n
    lags = [0.0] * len(runs)

    def shifted(k: int) -> np.ndarray:
        full = np.full((2, n), np.nan)
        full[:, runs[k].i0:runs[k].i0 + runs[k].m] = runs[k].values_mm
        return apply_warp(full, g.start_m, g.grid_m, Warp.constant(lags[k])) if lags[k] else full

    for _ in range(iterations + 1):
        stack = np.array([shifted(k) for k in range(len(runs))])
        tot = np.nansum(stack, axis=0)
        cnt = np.sum(np.isfinite(stack), axis=0)
        new = []
        for k in range(len(runs)):
            own = np.nan_to_num(stack[k])
            c_o = cnt - np.isfinite(stack[k])
            ref = np.where(c_o > 0, (tot - own) / np.maximum(c_o, 1), np.nan)
            full = np.full((2, n), np.nan)
            full[:, runs[k].i0:runs[k].i0 + runs[k].m] = runs[k].values_mm
            new.append(global_lag(full, ref, g.grid_m, search_m)[0] if np.isfinite(ref).any() else 0.0)
        # keep the frame at the mean placement
        mean_lag = float(np.mean(new))
        lags = [x - mean_lag for x in new]
    stack = np.array([shifted(k) for k in range(len(runs))])
    cnt = np.sum(np.isfinite(stack), axis=0)
    mean = np.where(cnt > 0, np.nansum(stack, axis=0) / np.maximum(cnt, 1), np.nan)
    return mean, lags
