"""What changed: a new run against the fused state, and step changes in a section's run series.

* :func:`detect_changes` — where a new (registered) run departs from the fused state by more than
  its uncertainty: a new or growing defect.  The difference of a run and the consensus carries
  only the *independent* parts of their errors (what every run gets wrong alike cancels), so the
  test statistic is ``z = (x − x̂) / √((1 − ρ) φ σ² + σ̂²_ind)``.  Neighbouring points are correlated
  (band-limited errors); the threshold is Bonferroni-corrected over the number of independent
  points of the run (its length over ``correlation_length_m``), so a clean run of any length
  raises a false flag with probability ``alpha``.  A flag must also be at least ``min_size_mm``.
* :func:`find_step_change` — an unrecorded intervention (tamping, renewal) in a section: the runs
  before and after some date describe two different tracks.  For every split of the time-ordered
  runs, the fused states before and after are compared, ``D = mean((x̂_A − x̂_B)² / (σ²_A + σ²_B))``
  over the section (≈ 1 when nothing changed); the largest ``D`` is tested against its null
  distribution (mean of ``N_eff`` χ²₁ values) with a Bonferroni factor for the splits tried.
* :func:`step_change` — the same question for a scalar series (e.g. a section's SD per run).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Sequence

import numpy as np
import scipy  # submodules load at first use: scipy.signal alone takes ~1 s to import

from trackscope.fusion.core import CHANNELS, FusionState, RunEstimate, RunRecord

__all__ = ["Change", "StepChange", "km_m", "change_statistic", "detect_changes", "confirm_changes",
           "tail_rate_per_km", "find_step_change", "step_change"]


def km_m(chainage_m: float) -> str:
    """Railway notation of a chainage: ``12+345.25`` (km + m, to the 0.25 m grid)."""
    c = float(chainage_m)
    sign = "-" if c < 0 else ""
    c = abs(c)
    km = int(c // 1000)
    return f"{sign}{km}+{c - 1000 * km:06.2f}"


@dataclass
class Change:
    """A place where a run departs from the fused state.

    Attributes
    ----------
    channel : str
    start_m, end_m, peak_m : float
        Stretch where the departure stands out and its largest point, chainage m.
    location : str
        ``peak_m`` as km+m.
    size_mm : float
        Run minus fused state at the peak, mm (+ = rail higher / to the right in the up frame).
    versine_size_mm : float
        The same difference as a 10 m chord versine, mm.
    z : float
        Peak normalised difference.
    p_value : float
        Probability that a run of this length shows so large a departure somewhere by chance,
        from the measured tail of the statistic (:data:`~trackscope.fusion.error_model.CHANGE_TAIL_RATE_PER_KM`),
        or — when confirmed — that two runs show it at the same place by chance.
    significant : bool
        ``p_value < alpha``.
    run_id : str
    confirmed_by : list of str
        Other runs that depart at the same place in the same direction.
    """

    channel: str
    start_m: float
    end_m: float
    peak_m: float
    location: str
    size_mm: float
    versine_size_mm: float
    z: float
    p_value: float
    significant: bool = True
    run_id: str = ""
    confirmed_by: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float):
                d[k] = float(f"{v:.4g}") if k == "p_value" else round(v, 3)
        return d


def tail_rate_per_km(z, channel: str, table: dict | None = None) -> np.ndarray:
    """Measured rate (clusters per km) of departures beyond ``|z|`` on runs with no change.

    Log-log interpolation of the calibration table; beyond its last point the last slope is
    continued, but no steeper than ``z^-3`` (the last points rest on few clusters).
    """
    from trackscope.fusion.error_model import CHANGE_TAIL_RATE_PER_KM

    tab = np.array((table or CHANGE_TAIL_RATE_PER_KM)[channel], dtype=float)
    tab = tab[tab[:, 1] > 0]  # thresholds never exceeded carry no information about the rate
    zt, rt = tab[:, 0], tab[:, 1]
    keep = np.concatenate([[True], np.diff(rt) < 0])
    zt, rt = zt[keep], rt[keep]
    lz = np.log(np.maximum(np.abs(np.asarray(z, dtype=float)), zt[0]))
    lr = np.interp(lz, np.log(zt), np.log(rt))
    if zt.size >= 2:
        # the last points rest on a few clusters: continue no steeper than z^-3 (conservative)
        slope = max((np.log(rt[-1]) - np.log(rt[-2])) / (np.log(zt[-1]) - np.log(zt[-2])), -3.0)
        beyond = lz > np.log(zt[-1])
        lr = np.where(beyond, np.log(rt[-1]) + slope * (lz - np.log(zt[-1])), lr)
    return np.exp(lr)


def change_statistic(state: FusionState, run: RunEstimate, record: RunRecord, *, min_runs: int = 2,
                     skip_end_m: float = 100.0) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Difference of a registered run from the fused state and its normalised form, per channel.

    ``z = (x − x̂) / √((1 − ρ) φ σ² + σ̂²_ind)`` on the run's slice (NaN where not tested: fewer than
    ``min_runs`` runs in the state, within ``skip_end_m`` of an end of the run's analysed stretch, or
    the channel excluded).

    Returns
    -------
    dict
        ``{channel: (d_mm, z)}``, arrays of shape (m,).
    """
    from trackscope.fusion.error_model import distance_to_end_m

    opts = state.options
    sl = slice(run.i0, run.i0 + run.m)
    exclude = (run, state.records[run.run_id]) if run.run_id in state.records else None
    contrib = state.contribution(run, record)
    out = {}
    for ch in CHANNELS:
        x, s, w = contrib[ch]
        if not record.included.get(ch, True):
            continue
        mean, _sd, cnt, sd_ind = state.consensus(ch, sl, exclude)
        rho = float(opts.common_fraction.get(ch, 0.0))
        ok = (w > 0) & np.isfinite(mean) & (cnt >= min_runs)
        ok &= distance_to_end_m(w > 0, state.grid.grid_m) >= skip_end_m
        denom = np.sqrt((1.0 - rho) * record.inflation.get(ch, 1.0) * s**2 + sd_ind**2)
        d = np.where(ok, x - mean, np.nan)
        out[ch] = (d, np.where(ok, d / np.where(ok, denom, 1.0), np.nan))
    return out


def detect_changes(state: FusionState, run: RunEstimate, record: RunRecord, *, alpha: float = 0.01,
                   candidate_p: float = 0.5, min_size_mm: float = 1.0, merge_m: float = 5.0, min_runs: int = 2,
                   skip_end_m: float = 100.0, z_min: float = 4.0) -> list[Change]:
    """Where a registered run departs from the fused state (call it before adding the run).

    Parameters
    ----------
    state : FusionState
        The fused state without the run (if the run is in it, it is left out).
    run : RunEstimate
    record : RunRecord
        The run's registration and inflation (from :func:`~trackscope.fusion.core.check_run`).
    alpha : float
        A departure is ``significant`` when the probability of one so large anywhere on a run of
        this length without any change is below ``alpha``.
    candidate_p : float
        Less significant departures down to this probability are returned as candidates
        (``significant=False``): a second run at the same place confirms them
        (:func:`confirm_changes`).
    min_size_mm : float
        Smallest departure reported, mm.
    merge_m : float
        Departures closer than this are one change.
    min_runs, skip_end_m : see :func:`change_statistic`.
    z_min : float
        Departures below this |z| are never reported.

    Returns
    -------
    list of Change
        Sorted by chainage.
    """
    from trackscope.track.versine import versine

    g = state.grid
    stat = change_statistic(state, run, record, min_runs=min_runs, skip_end_m=skip_end_m)
    tested_km = max((float(np.isfinite(z).sum()) * g.grid_m / 1000.0 for _d, z in stat.values()), default=0.0)
    out: list[Change] = []
    c = g.start_m + g.grid_m * (run.i0 + np.arange(run.m))
    gap = int(round(merge_m / g.grid_m))
    for ch, (d, z) in stat.items():
        hit = np.isfinite(z) & (np.abs(z) > z_min) & (np.abs(d) >= min_size_mm)
        if not hit.any():
            continue
        vd = versine(np.where(np.isfinite(d), d, 0.0), g.grid_m, 10.0)
        idx = np.flatnonzero(hit)
        for grp in np.split(idx, np.flatnonzero(np.diff(idx) > gap) + 1):
            a, b = grp[0], grp[-1]
            k = a + int(np.argmax(np.abs(z[a:b + 1])))
            zk = float(z[k])
            p = float(-np.expm1(-float(tail_rate_per_km(zk, ch)) * tested_km))
            if p > candidate_p:
                continue
            lo, hi = max(k - 20, 0), min(k + 21, run.m)
            vs = vd[lo:hi]
            vpk = float(vs[np.nanargmax(np.abs(vs))]) if np.isfinite(vs).any() else float("nan")
            out.append(Change(ch, float(c[a]), float(c[b]), float(c[k]), km_m(c[k]), float(d[k]), vpk, zk, p,
                              p < alpha, run.run_id))
    out.sort(key=lambda ch_: (ch_.peak_m, ch_.channel))
    return out


def confirm_changes(new: Sequence[Change], earlier: Sequence[Change], *, within_m: float = 5.0,
                    alpha: float = 0.01) -> list[Change]:
    """Mark departures that other runs showed at the same place, in the same direction.

    For a departure of run B with an earlier departure of run A within ``within_m``, the chance of
    both by accident is ``p_B`` times the chance that run A had a departure as large within that
    window (its measured rate times the window length).

    Returns
    -------
    list of Change
        ``new`` with ``confirmed_by``, ``p_value`` and ``significant`` updated.
    """
    out = []
    for ch_new in new:
        best = ch_new.p_value
        by = []
        for e in earlier:
            if e.run_id == ch_new.run_id or e.channel != ch_new.channel or np.sign(e.size_mm) != np.sign(ch_new.size_mm):
                continue
            if abs(e.peak_m - ch_new.peak_m) > within_m:
                continue
            local = float(tail_rate_per_km(e.z, e.channel)) * 2.0 * within_m / 1000.0
            best = min(best, ch_new.p_value * min(local, 1.0))
            by.append(e.run_id)
        out.append(replace(ch_new, p_value=best, significant=best < alpha, confirmed_by=sorted(set(by))))
    return out


@dataclass
class StepChange:
    """An abrupt change of a section between two consecutive runs (or series values).

    Attributes
    ----------
    index : int
        First run (value) after the change, in time order.
    time_days : float
        Midway between the last run before and the first run after, days.
    after_days, before_days : float
        Times of those two runs, days.
    statistic : float
        ``D`` (:func:`find_step_change`) or the F statistic (:func:`step_change`).
    p_value : float
        Bonferroni-adjusted over the splits tried.
    size : float
        RMS difference of the fused states before and after (mm) or the change of the mean.
    significant : bool
    """

    index: int
    time_days: float
    before_days: float
    after_days: float
    statistic: float
    p_value: float
    size: float
    significant: bool
    channel: str = ""

    def to_dict(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def find_step_change(state: FusionState, runs: Sequence[RunEstimate], start_m: float, end_m: float, *,
                     alpha: float = 0.001, min_size_mm: float = 0.2, min_runs_each: int = 2,
                     correlation_length_m: float = 2.0, channels: Sequence[str] = CHANNELS
                     ) -> StepChange | None:
    """The most significant split of a section's time-ordered runs into "before" and "after".

    Parameters
    ----------
    state : FusionState
        Carries every run's registration and weight (its ``records``).
    runs : sequence of RunEstimate
        The runs (those without a record in ``state`` or fully excluded are ignored).
    start_m, end_m : float
        The section, chainage m.
    alpha : float
        False-alarm probability over all splits tried.
    min_size_mm : float
        A significant split must also change the fused profile by at least this RMS, mm.
    min_runs_each : int
        Fewest runs on each side of a split.
    correlation_length_m : float
        Sets the number of independent points of the section.
    channels : sequence of str

    Returns
    -------
    StepChange or None
        The best split (``significant`` says whether it passed), None with too few runs.
    """
    g = state.grid
    a = max(int(math.ceil((start_m - g.start_m) / g.grid_m - 1e-9)), 0)
    b = min(int(math.ceil((end_m - g.start_m) / g.grid_m - 1e-9)), g.n)
    if b - a < 8:
        return None
    use = [r for r in runs if r.run_id in state.records and not state.records[r.run_id].excluded
           and r.i0 < b and r.i0 + r.m > a]
    use.sort(key=lambda r: r.time_days)
    if len(use) < 2 * min_runs_each:
        return None
    L = b - a
    # per run, per channel: w, w x, w^2 var_ind on the section (common parts cancel in A - B)
    tot = {ch: np.zeros((3, L)) for ch in channels}
    parts = []
    for r in use:
        rec = state.records[r.run_id]
        con = state.contribution(r, rec)
        lo, hi = max(a, r.i0), min(b, r.i0 + r.m)
        item = {}
        for ch in channels:
            x, s, w = con[ch]
            rho = float(state.options.common_fraction.get(ch, 0.0))
            arr = np.zeros((3, L))
            js = slice(lo - r.i0, hi - r.i0)
            jt = slice(lo - a, hi - a)
            arr[0, jt] = w[js]
            arr[1, jt] = w[js] * x[js]
            arr[2, jt] = w[js] ** 2 * (1.0 - rho) * s[js] ** 2
            item[ch] = arr
            tot[ch] += arr
        parts.append(item)
    best = None
    run_A = {ch: np.zeros((3, L)) for ch in channels}
    n_splits = len(use) - 2 * min_runs_each + 1
    for k in range(1, len(use)):
        for ch in channels:
            run_A[ch] += parts[k - 1][ch]
        if k < min_runs_each or len(use) - k < min_runs_each:
            continue
        num = 0.0
        n_pts = 0
        diff2 = 0.0
        for ch in channels:
            A = run_A[ch]
            B = tot[ch] - A
            ok = (A[0] > 0) & (B[0] > 0)
            if ok.sum() < 8:
                continue
            mA = A[1, ok] / A[0, ok]
            mB = B[1, ok] / B[0, ok]
            vA = A[2, ok] / A[0, ok] ** 2
            vB = B[2, ok] / B[0, ok] ** 2
            num += float(np.sum((mA - mB) ** 2 / (vA + vB)))
            diff2 += float(np.sum((mA - mB) ** 2))
            n_pts += int(ok.sum())
        if n_pts == 0:
            continue
        D = num / n_pts
        if best is None or D > best[0]:
            best = (D, k, math.sqrt(diff2 / n_pts), n_pts)
    if best is None:
        return None
    D, k, size, n_pts = best
    n_eff = max(n_pts * g.grid_m / correlation_length_m, 1.0)
    # mean of n_eff independent chi2_1 values: chi2_{n_eff} / n_eff
    p = min(1.0, n_splits * float(scipy.stats.chi2.sf(D * n_eff, n_eff)))
    before, after = use[k - 1].time_days, use[k].time_days
    return StepChange(k, 0.5 * (before + after), before, after, float(D), p, float(size),
                      bool(p < alpha and size >= min_size_mm), ",".join(channels))


def step_change(t, y, sigma=None, *, min_segment: int = 2, alpha: float = 0.01) -> StepChange | None:
    """Single change point in the mean of a scalar series (two constant segments vs one).

    Parameters
    ----------
    t : array_like, shape (n,)
        Times, days (any order; sorted here).
    y : array_like, shape (n,)
    sigma : array_like, shape (n,), optional
        1σ of each value (weights); default equal.
    min_segment : int
        Fewest values on each side.
    alpha : float
        Significance level after the Bonferroni factor for the splits tried.

    Returns
    -------
    StepChange or None
        ``statistic`` is the F statistic of the two-mean model, ``size`` the change of the mean.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    w = np.ones_like(y) if sigma is None else 1.0 / np.asarray(sigma, dtype=float) ** 2
    ok = np.isfinite(t) & np.isfinite(y) & np.isfinite(w)
    t, y, w = t[ok], y[ok], w[ok]
    order = np.argsort(t, kind="stable")
    t, y, w = t[order], y[order], w[order]
    n = y.size
    if n < 2 * min_segment + 1:
        return None
    m0 = np.sum(w * y) / np.sum(w)
    rss0 = float(np.sum(w * (y - m0) ** 2))
    best = None
    for k in range(min_segment, n - min_segment + 1):
        ma = np.sum(w[:k] * y[:k]) / np.sum(w[:k])
        mb = np.sum(w[k:] * y[k:]) / np.sum(w[k:])
        rss1 = float(np.sum(w[:k] * (y[:k] - ma) ** 2) + np.sum(w[k:] * (y[k:] - mb) ** 2))
        if best is None or rss1 < best[0]:
            best = (rss1, k, mb - ma)
    rss1, k, delta = best
    dof = n - 2
    F = (rss0 - rss1) / max(rss1 / dof, 1e-300)
    n_splits = n - 2 * min_segment + 1
    p = min(1.0, n_splits * float(scipy.stats.f.sf(F, 1, dof)))
    return StepChange(k, 0.5 * (t[k - 1] + t[k]), float(t[k - 1]), float(t[k]), float(F), p, float(delta),
                      bool(p < alpha))
