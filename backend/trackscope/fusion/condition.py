"""The fused condition as engineers read it: the profile table, per-section figures, repeatability.

* :func:`fused_table` — spec section 4: the section-3 columns on the line's chainage plus
  ``vertical_sd_mm``, ``lateral_sd_mm``, ``n_runs``; ``speed_kmh`` is the weighted mean speed of the
  contributing runs; every value but ``distance_m`` empty where no run contributed.  The σ there
  is the fused value's uncertainty at that chainage: the profile's own (independent part with the
  local Birge ratio, plus the part common to all runs) and the consensus frame's chainage
  uncertainty times the profile's slope.
* :func:`section_condition` — per section and channel: fused 200 m SD (bias-corrected), peak
  10 m versine with its location, tolerance exceedances of the fused versine, coverage.
* :func:`repeatability` — run-to-run agreement: every run's RMS difference from the consensus of
  the others over the section, their pooled RMS, the 95th percentile of the absolute difference
  and the share of points within 1/8 in (3.175 mm, 49 CFR 213.333's repeatability figure).
* :func:`section_series` — the fused 200 m SD / peak versine of a section over time (time bins of
  runs), for :mod:`trackscope.fusion.trend`.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import pandas as pd

from trackscope.fusion.changes import km_m
from trackscope.fusion.core import CHANNELS, FusionState, LineGrid, RunEstimate
from trackscope.fusion.error_model import placement_sigma_m, run_sd
from trackscope.fusion.registration import Warp, apply_warp
from trackscope.track.stats import segment_sd
from trackscope.track.versine import versine

__all__ = ["FUSED_COLUMNS", "fused_table", "fused_csv", "fused_arrays", "section_condition", "section_metrics",
           "repeatability", "run_section_residuals", "section_series", "run_from_profile", "REPEATABILITY_MM", "SPEED_NOTE"]

#: Spec section 4 columns, in order.
FUSED_COLUMNS = ("distance_m", "speed_kmh", "vertical_mm", "lateral_mm", "vertical_versine_mm", "lateral_versine_mm",
                 "vertical_sd_mm", "lateral_sd_mm", "n_runs")
#: What the fused CSV's speed_kmh column holds (spec section 4 asks to say it).
SPEED_NOTE = "speed_kmh: weighted mean speed of the contributing runs (vertical-channel weights)"
#: 49 CFR 213.333: 1/8 inch between runs.
REPEATABILITY_MM = 3.175


def _slice(grid: LineGrid, from_m: float | None, to_m: float | None) -> slice:
    a = 0 if from_m is None else max(int(math.ceil((from_m - grid.start_m) / grid.grid_m - 1e-9)), 0)
    b = grid.n if to_m is None else min(int(math.floor((to_m - grid.start_m) / grid.grid_m + 1e-9)) + 1, grid.n)
    return slice(a, max(a, b))


def fused_arrays(state: FusionState, from_m: float | None = None, to_m: float | None = None,
                 *, pad_m: float = 10.0) -> dict[str, np.ndarray]:
    """The fused condition on (part of) the grid as arrays.

    Parameters
    ----------
    state : FusionState
    from_m, to_m : float, optional
        Chainage range, m (default: the whole grid).
    pad_m : float
        Extra chainage computed on both sides so the versines at the range ends are defined.

    Returns
    -------
    dict of ndarray
        ``distance_m``, ``speed_kmh``, ``{ch}_mm``, ``{ch}_versine_mm``, ``{ch}_sd_mm`` (total),
        ``{ch}_sd_shape_mm`` (without the frame term), ``{ch}_n_runs``, ``n_runs`` (runs
        contributing to either channel), ``frame_sd_m``, ``frame_offset_m`` (the correction from the
        consensus frame to the runs' mean placement that was applied: non-zero after incremental
        updates, about 0 after a batch fusion).
    """
    g = state.grid
    sl = _slice(g, from_m, to_m)
    # padding: the versines at the range ends, and the frame correction's source points
    offset_all = state.frame_offset_m()
    pad = int(round((pad_m + float(np.max(np.abs(offset_all)) if offset_all.size else 0.0)) / g.grid_m)) + 2
    big = slice(max(sl.start - pad, 0), min(sl.stop + pad, g.n))
    inner = slice(sl.start - big.start, sl.stop - big.start)
    c_big = g.chainage_m[big]
    # the consensus frame -> the runs' mean placement: out(c) = consensus(c - offset(c))
    frame_warp = Warp(c_big, -offset_all[big], np.full(c_big.size, np.nan)) if c_big.size > 1 else Warp.identity()
    shifted = bool(np.any(offset_all[big] != 0.0))

    def to_frame(values: np.ndarray, linear: bool = False) -> np.ndarray:
        if not shifted:
            return values
        return apply_warp(values, g.start_m + big.start * g.grid_m, g.grid_m, frame_warp, linear=linear)

    out: dict[str, np.ndarray] = {"distance_m": g.chainage_m[sl]}
    out["speed_kmh"] = to_frame(state.speed_kmh(big), linear=True)[inner]
    frame = to_frame(state.frame_sd_m("vertical", big), linear=True)
    out["frame_sd_m"] = frame[inner]
    out["frame_offset_m"] = offset_all[sl]
    n_any = np.zeros(sl.stop - sl.start, dtype=np.int32)
    for ch in CHANNELS:
        mean, sd, cnt, _ind = state.consensus(ch, big)
        mean = to_frame(mean)
        sd = to_frame(sd, linear=True)
        if shifted:
            cf = to_frame(cnt.astype(float), linear=True)
            cnt = np.where(np.isfinite(cf) & np.isfinite(mean), np.rint(np.nan_to_num(cf)), 0).astype(np.int32)
        slope = np.gradient(np.where(np.isfinite(mean), mean, 0.0), g.grid_m)
        slope = np.where(np.isfinite(mean), slope, np.nan)
        total = np.sqrt(sd**2 + (slope * frame) ** 2)
        vers = versine(mean, g.grid_m, 10.0)
        out[f"{ch}_mm"] = mean[inner]
        out[f"{ch}_versine_mm"] = vers[inner]
        out[f"{ch}_sd_mm"] = total[inner]
        out[f"{ch}_sd_shape_mm"] = sd[inner]
        out[f"{ch}_n_runs"] = cnt[inner]
        n_any = np.maximum(n_any, cnt[inner])
    out["n_runs"] = n_any
    return out


def fused_table(state: FusionState, from_m: float | None = None, to_m: float | None = None) -> pd.DataFrame:
    """The fused condition in the spec's section-4 columns (NaN where no run contributed).

    Parameters
    ----------
    state : FusionState
    from_m, to_m : float, optional
        Chainage range, m.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`FUSED_COLUMNS`; ``n_runs`` is NaN (an empty cell) where it is 0.
    """
    arr = fused_arrays(state, from_m, to_m)
    df = pd.DataFrame({c: arr[c] for c in FUSED_COLUMNS if c != "n_runs"})
    df["n_runs"] = pd.array(np.where(arr["n_runs"] > 0, arr["n_runs"], 0), dtype="Int64")
    df.loc[arr["n_runs"] == 0, "n_runs"] = pd.NA
    none = arr["n_runs"] == 0
    for c in FUSED_COLUMNS[1:-1]:
        df.loc[none, c] = np.nan
    return df


def fused_csv(state: FusionState, from_m: float | None = None, to_m: float | None = None) -> str:
    """:func:`fused_table` as CSV text (empty cells where no run contributed)."""
    import io

    buf = io.StringIO()
    fused_table(state, from_m, to_m).to_csv(buf, index=False, na_rep="", float_format="%.3f", lineterminator="\n")
    return buf.getvalue()


def _maintenance_level(table, channel: str, kind: str):
    """The least severe level of a kind for a channel (its name and smallest limit), or None."""
    if table is None:
        return None
    rows = table.levels_for(channel, kind)
    if not rows:
        return None
    names = sorted({r.name for r in rows}, key=table.rank)
    first = names[0]
    lim = min(r.limit_mm for r in rows if r.name == first)
    return first, float(lim)


def section_condition(state: FusionState, start_m: float, end_m: float, *, table=None, code: str = "",
                      in_curve=None) -> dict[str, Any]:
    """Per-channel figures of the fused condition over one section.

    Parameters
    ----------
    state : FusionState
    start_m, end_m : float
        The section, chainage m.
    table : trackscope.track.tolerances.ToleranceTable, optional
        The line's tolerance table: exceedances of the fused 10 m versine and maintenance levels.
    code : str
        Section code (echoed).
    in_curve : callable(chainage_m) -> bool array, optional
        For curve-dependent tolerance rows.

    Returns
    -------
    dict
        ``code, start_m, end_m`` and per channel: ``covered_m``, ``median_runs``, ``sd_200m`` (list of
        segments with the fused SD, bias-corrected: ``sqrt(max(SD² − mean σ², 0))``), ``max_sd_mm``,
        ``mean_sd_mm``, ``peak_versine_mm`` / ``peak_m`` / ``peak_location``, ``mean_fused_sd_mm``,
        ``exceedances`` (list of dicts), ``maintenance_level`` (name, kind, limit).
    """
    from trackscope.track.tolerances import find_exceedances

    arr = fused_arrays(state, start_m, end_m - 1e-9)
    d = arr["distance_m"]
    out: dict[str, Any] = {"code": code, "start_m": float(start_m), "end_m": float(end_m)}
    for ch in CHANNELS:
        x = arr[f"{ch}_mm"]
        sd = arr[f"{ch}_sd_shape_mm"]
        fin = np.isfinite(x)
        info: dict[str, Any] = {"covered_m": float(fin.sum() * state.grid.grid_m),
                                "median_runs": float(np.median(arr[f"{ch}_n_runs"][fin])) if fin.any() else 0.0,
                                "mean_fused_sd_mm": float(np.nanmean(arr[f"{ch}_sd_mm"])) if fin.any() else None}
        segs = segment_sd(d, x, 200.0, start_m=start_m) if fin.any() else []
        for s in segs:
            m = (d >= s["start_m"]) & (d < s["end_m"]) & fin
            if s["sd"] is not None and m.any():
                # the fused value's own error adds in quadrature to the track's SD
                s["sd_raw"] = s["sd"]
                s["sd"] = float(math.sqrt(max(s["sd"] ** 2 - float(np.mean(sd[m] ** 2)), 0.0)))
        info["sd_200m"] = [{"start_m": s["start_m"], "end_m": s["end_m"], "sd_mm": s["sd"]} for s in segs]
        sds = [s["sd"] for s in segs if s["sd"] is not None]
        info["max_sd_mm"] = float(max(sds)) if sds else None
        info["mean_sd_mm"] = float(np.mean(sds)) if sds else None
        v = arr[f"{ch}_versine_mm"]
        if np.isfinite(v).any():
            k = int(np.nanargmax(np.abs(v)))
            info.update(peak_versine_mm=float(v[k]), peak_m=float(d[k]), peak_location=km_m(d[k]))
        else:
            info.update(peak_versine_mm=None, peak_m=None, peak_location=None)
        exc = []
        lvl = None
        if table is not None and np.isfinite(v).any():
            curve = in_curve(d) if in_curve is not None else None
            exc = [e.to_dict() for e in find_exceedances(d, v, table, ch, "versine_10m", speed_kmh=arr["speed_kmh"],
                                                         in_curve=curve)]
            for kind in ("sd_200m", "versine_10m"):
                ml = _maintenance_level(table, ch, kind)
                if ml is not None:
                    lvl = {"name": ml[0], "kind": kind, "limit_mm": ml[1]}
                    break
        info["exceedances"] = exc
        info["maintenance_level"] = lvl
        out[ch] = info
    return out


def repeatability(state: FusionState, runs: Sequence[RunEstimate], start_m: float, end_m: float
                  ) -> dict[str, Any]:
    """Run-to-run agreement over a section (each included run against the consensus of the others).

    Parameters
    ----------
    state : FusionState
    runs : sequence of RunEstimate
        Runs in the state.
    start_m, end_m : float

    Returns
    -------
    dict
        Per channel: ``runs`` (list of ``{run_id, rms_diff_mm, p95_abs_diff_mm, n}``),
        ``pooled_rms_diff_mm``, ``p95_abs_diff_mm``, ``within_eighth_inch`` (share of points with
        ``|run − others| <= 3.175 mm``).
    """
    g = state.grid
    sl = _slice(g, start_m, end_m - 1e-9)
    out: dict[str, Any] = {}
    for ch in CHANNELS:
        rows, diffs = [], []
        for r in runs:
            rec = state.records.get(r.run_id)
            if rec is None or not rec.included.get(ch, True):
                continue
            lo, hi = max(sl.start, r.i0), min(sl.stop, r.i0 + r.m)
            if hi - lo < 40:
                continue
            mean, _sd, cnt, _ind = state.consensus(ch, slice(lo, hi), (r, rec))
            x, _s, w = state.contribution(r, rec)[ch]
            xs = x[lo - r.i0:hi - r.i0]
            ok = (w[lo - r.i0:hi - r.i0] > 0) & np.isfinite(mean) & (cnt >= 1)
            if ok.sum() < 40:
                continue
            dd = xs[ok] - mean[ok]
            diffs.append(dd)
            rows.append({"run_id": r.run_id, "rms_diff_mm": float(np.sqrt(np.mean(dd**2))),
                         "p95_abs_diff_mm": float(np.percentile(np.abs(dd), 95)), "n": int(ok.sum())})
        if diffs:
            allv = np.concatenate(diffs)
            out[ch] = {"runs": rows, "pooled_rms_diff_mm": float(np.sqrt(np.mean(allv**2))),
                       "p95_abs_diff_mm": float(np.percentile(np.abs(allv), 95)),
                       "within_eighth_inch": float(np.mean(np.abs(allv) <= REPEATABILITY_MM))}
        else:
            out[ch] = {"runs": [], "pooled_rms_diff_mm": None, "p95_abs_diff_mm": None, "within_eighth_inch": None}
    return out


def section_metrics(state: FusionState, start_m: float, end_m: float) -> dict[str, Any]:
    """The section's fused 200 m SD (mean over its segments, bias-corrected) with its 1σ, and the peak
    |10 m versine|, per channel (``{ch}_sd_mm``, ``{ch}_sd_sigma_mm``, ``{ch}_peak_versine_mm``; None
    where the section is not covered), and the median number of runs (``n_runs``)."""
    g = state.grid
    sl = _slice(g, start_m, end_m - 1e-9)
    d = g.chainage_m[sl]
    row: dict[str, Any] = {}
    n_med = []
    for ch in CHANNELS:
        mean, sd, cnt, _ind = state.consensus(ch, sl)
        segs = segment_sd(d, mean, 200.0, start_m=start_m) if np.isfinite(mean).any() else []
        vals, sigs = [], []
        for s in segs:
            m = (d >= s["start_m"]) & (d < s["end_m"]) & np.isfinite(mean)
            if s["sd"] is None or not m.any():
                continue
            var_e = float(np.mean(sd[m] ** 2))
            vals.append(math.sqrt(max(s["sd"] ** 2 - var_e, 0.0)))
            # SD of an SD estimate over ~n_eff independent points (5 m apart), plus the error's share
            n_eff = max(m.sum() * g.grid_m / 5.0, 2.0)
            sigs.append(s["sd"] / math.sqrt(2.0 * n_eff) + var_e / max(2 * s["sd"], 1e-9))
        v = versine(mean, g.grid_m, 10.0)
        row[f"{ch}_sd_mm"] = float(np.mean(vals)) if vals else None
        row[f"{ch}_sd_sigma_mm"] = float(math.sqrt(np.sum(np.square(sigs))) / len(sigs)) if sigs else None
        row[f"{ch}_peak_versine_mm"] = float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else None
        if (cnt > 0).any():
            n_med.append(float(np.median(cnt[cnt > 0])))
    row["n_runs"] = int(max(n_med)) if n_med else 0
    return row


def run_section_residuals(state: FusionState, run: RunEstimate, record, sections) -> dict[str, Any]:
    """A run's difference from the consensus of the others, per section and channel.

    Parameters
    ----------
    sections : iterable of (code, start_m, end_m)

    Returns
    -------
    dict
        ``{section_code: {channel: {"rms_diff_mm", "p95_abs_diff_mm", "within_eighth_inch", "n"}}}`` for the
        sections the run covers with at least 40 compared points.
    """
    g = state.grid
    exclude = (run, state.records[run.run_id]) if run.run_id in state.records else None
    contrib = state.contribution(run, record)
    out: dict[str, Any] = {}
    for code, start_m, end_m in sections:
        sl = _slice(g, start_m, end_m - 1e-9)
        lo, hi = max(sl.start, run.i0), min(sl.stop, run.i0 + run.m)
        if hi - lo < 40:
            continue
        item = {}
        for ch in CHANNELS:
            x, _s, w = contrib[ch]
            mean, _sd, cnt, _ind = state.consensus(ch, slice(lo, hi), exclude)
            xs = x[lo - run.i0:hi - run.i0]
            ok = (w[lo - run.i0:hi - run.i0] > 0) & np.isfinite(mean) & (cnt >= 1)
            if ok.sum() < 40:
                continue
            dd = xs[ok] - mean[ok]
            item[ch] = {"rms_diff_mm": float(np.sqrt(np.mean(dd**2))), "p95_abs_diff_mm": float(np.percentile(np.abs(dd), 95)),
                        "within_eighth_inch": float(np.mean(np.abs(dd) <= REPEATABILITY_MM)), "n": int(ok.sum())}
        if item:
            out[code] = item
    return out


def section_series(state: FusionState, runs: Sequence[RunEstimate], start_m: float, end_m: float, *,
                   bin_days: float = 1.0, min_runs: int = 1) -> list[dict[str, Any]]:
    """The section's fused condition over time: one point per time bin of runs.

    The runs of each bin (``bin_days`` long, in the current maintenance epoch of the section) are
    fused with the registrations and weights the state holds, and the bin's
    :func:`section_metrics` are taken.

    Returns
    -------
    list of dict
        ``time_days`` (mean time of the bin's runs), ``n_runs`` and the :func:`section_metrics` fields.
    """
    g = state.grid
    sl = _slice(g, start_m, end_m - 1e-9)
    use = [r for r in runs if r.run_id in state.records and not state.records[r.run_id].excluded
           and r.i0 < sl.stop and r.i0 + r.m > sl.start]
    if not use:
        return []
    t = np.array([r.time_days for r in use])
    bins = np.floor((t - t.min()) / bin_days).astype(int)
    out = []
    for b in np.unique(bins):
        members = [r for r, k in zip(use, bins) if k == b]
        if len(members) < min_runs:
            continue
        sub = FusionState(g, state.options)
        sub.epoch_days = state.epoch_days
        for r in members:
            sub.add(r, state.records[r.run_id])
        row = section_metrics(sub, start_m, end_m)
        row.update(time_days=float(np.mean([r.time_days for r in members])), n_runs=len(members))
        out.append(row)
    return out


def run_from_profile(run_id: str, grid: LineGrid, profile: pd.DataFrame, *, time_days: float = 0.0,
                     direction: str | None = None, chainage_sd_m: float | None = None, info: dict | None = None,
                     model: dict | None = None, summary: dict | None = None) -> RunEstimate:
    """A :class:`RunEstimate` from a pipeline profile on line chainage (spec section-3 columns).

    The per-point σ comes from the error model (:func:`trackscope.fusion.error_model.run_sd`)
    unless the frame has ``vertical_sd_mm`` / ``lateral_sd_mm`` columns.

    Parameters
    ----------
    run_id : str
    grid : LineGrid
    profile : pandas.DataFrame
        ``distance_m`` (line chainage, up frame), ``speed_kmh``, ``vertical_mm``, ``lateral_mm``.
    time_days : float
    direction : str, optional
    chainage_sd_m : float, optional
        The run's chainage σ, m; default from ``summary`` (:func:`~trackscope.fusion.error_model.placement_sigma_m`),
        else 1 m (the calibration runs' median placement σ).
    info : dict, optional
    model : dict, optional
        Error model per channel.
    summary : dict, optional
        The pipeline's ``AnalysisResult.summary`` of the run.
    """
    c = profile["distance_m"].to_numpy(dtype=float)
    spd = profile["speed_kmh"].to_numpy(dtype=float)
    vals = {ch: profile[f"{ch}_mm"].to_numpy(dtype=float) for ch in CHANNELS}
    sds = {}
    step = float(np.median(np.diff(c))) if c.size > 1 else grid.grid_m
    for ch in CHANNELS:
        col = f"{ch}_sd_mm"
        if col in profile.columns:
            sds[ch] = profile[col].to_numpy(dtype=float)
        else:
            sds[ch] = run_sd(vals[ch], spd, abs(step), ch, model)
    if chainage_sd_m is None:
        chainage_sd_m = placement_sigma_m(summary)
    return RunEstimate.from_profile(run_id, grid, c, vals["vertical"], vals["lateral"], sds["vertical"],
                                    sds["lateral"], spd, time_days=time_days, direction=direction,
                                    info=info, chainage_sd_m=1.0 if chainage_sd_m is None else float(chainage_sd_m))
