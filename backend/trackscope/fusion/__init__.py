"""Multi-run fusion of a line's condition (issue 9): pure numerics, no database, no web.

Modules
-------
:mod:`.error_model`
    Calibrated per-point uncertainty of one run's estimate (speed, distance to a stretch end,
    local irregularity) and the share of it that every run makes alike.
:mod:`.registration`
    Registration of a run to the consensus by the profile itself: global lag, window lags,
    smooth warp (constant shift, stretch and slow drift).
:mod:`.core`
    Sufficient statistics per grid point (:class:`~.core.FusionState`), incremental
    :func:`~.core.add_run`, robust batch :func:`~.core.fuse_runs`, run checks and exclusions,
    the plain-mean baseline.
:mod:`.changes`
    Change detection of a new run against the fused state, step changes in a section's run
    series, maintenance epochs.
:mod:`.trend`
    Degradation trend with confidence band and the forecast of the date a level is crossed.
:mod:`.condition`
    Per-section condition from a fused state: 200 m SD, peaks, exceedances, repeatability; the
    fused profile table (spec section 4 columns).

Layer: uses :mod:`trackscope.track` only (after ``track``, before ``ingest``).
"""
