"""TrackScope track layer: track-geometry maths on distance-sampled profiles.

Modules: :mod:`.filters` (grid resampling, the spec's 6-60 m band-pass), :mod:`.psd` (FRA PSD
model, Welch PSD, class assignment), :mod:`.generator` (spectral-representation profiles),
:mod:`.versine` (chord versine / mid-chord offset and restoration), :mod:`.stats` (200 m SD,
RMSE / RMSD / CC, Hilbert diagnostic), :mod:`.tolerances` (threshold tables, exceedances),
:mod:`.hunting` (Klingel hunting wavelength).  Uses nothing from ``trackscope.estimation``.
"""
