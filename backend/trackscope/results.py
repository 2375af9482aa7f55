"""Result records shared by the track maths, the pipeline and the service, and their file formats.

Plain dataclasses with ``to_dict()`` so that they can be stored as JSON and served by the API.
Distances are chainage (m) when the run is referenced to a line, otherwise distance travelled.
The column lists and CSV writers of the profile (spec section 3) and of the exceedances are the
one definition that the CLI, the API and the stored arrays use.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

#: Spec section 3: profile result columns, in order.
PROFILE_COLUMNS = (
    "distance_m",
    "speed_kmh",
    "vertical_mm",
    "lateral_mm",
    "vertical_versine_mm",
    "lateral_versine_mm",
)
#: The profile's value columns (stored per analysis; the position is the grid).
PROFILE_VALUE_COLUMNS = PROFILE_COLUMNS[1:]
#: Fields of an exceedance in order (the keys of :meth:`Exceedance.to_dict`, the exceedance CSV's
#: columns; the service adds ``section``).
EXCEEDANCE_FIELDS = ("channel", "kind", "level", "threshold_mm", "start_m", "end_m", "peak_m", "peak_mm",
                     "length_m")


def profile_to_csv(profile) -> str:
    """Format a profile frame as the spec's section-3 CSV.

    Parameters
    ----------
    profile : pandas.DataFrame
        Columns :data:`PROFILE_COLUMNS`; NaN where the speed was too low to analyse.

    Returns
    -------
    str
        CSV text; NaN cells are written empty, never as zero; 3 decimals.
    """
    arr = np.column_stack([profile[c].to_numpy(dtype=float) for c in PROFILE_COLUMNS])
    return ",".join(PROFILE_COLUMNS) + "\n" + format_fixed3_rows(arr)


#: Above this magnitude ``x * 1000`` is no longer an exact integer in float64: printf formatting.
_FIXED3_EXACT_LIMIT = 1e12


def format_fixed3_rows(values) -> str:
    """Rows of comma-separated cells, each printed as ``"%.3f" % x`` (NaN: an empty cell).

    The text is the same, character for character, as formatting every cell with ``"%.3f"``
    (pandas' ``to_csv(float_format="%.3f", na_rep="")``), but built with array operations: an hour's
    profile has 2 million cells, which printf-style formatting took about 1.4 s to write and this
    0.3 s (measured 2026-12-17).

    Parameters
    ----------
    values : array_like, shape (n, m)
        Cells, in any unit.

    Returns
    -------
    str
        ``n`` lines, each ending in ``"\\n"``.
    """
    x = np.asarray(values, dtype=float)
    if x.ndim != 2:
        raise ValueError("values must be a 2-D array")
    n, m = x.shape
    if n == 0:
        return ""
    finite = np.isfinite(x)
    if not (finite | np.isnan(x)).all() or (finite.any() and np.abs(x[finite]).max() >= _FIXED3_EXACT_LIMIT):
        # infinities or huge values: printf formatting, cell by cell
        return "".join(",".join("%.3f" % v if v == v else "" for v in row) + "\n" for row in x.tolist())
    scaled = np.where(finite, np.abs(x) * 1000.0, 0.0)
    q = np.rint(scaled)
    # ``abs(x) * 1000`` carries a rounding error of up to half an ulp; where it lies that close to a
    # half-way point, the decimal rounding of the exact binary value decides: take printf's own digits
    frac = scaled - np.floor(scaled)
    near_tie = finite & (np.abs(frac - 0.5) <= scaled * 4.5e-16 + 1e-300)
    if near_tie.any():
        q[near_tie] = [round(abs(float("%.3f" % v)) * 1000.0) for v in x[near_tie].tolist()]
    q = q.astype(np.int64)
    whole, thousandths = np.divmod(q, 1000)
    if int(whole.max()) < 2**31:
        whole = whole.astype(np.int32)  # faster arithmetic
    thousandths = thousandths.astype(np.int16)
    negative = finite & np.signbit(x)  # printf writes "-0.000" for small negatives and -0.0
    widths = [len(str(int(whole[:, j].max()))) for j in range(m)]
    # Characters in a (character position, line) array, so that each position is written as one
    # contiguous row; 0 = no character, dropped at the end.  Per cell: sign, digits right-aligned,
    # point, 3 decimals, then "," or the newline.
    chars = np.zeros((sum(widths) + 6 * m, n), dtype=np.uint8)
    start = 0
    for j in range(m):
        width = widths[j]
        w = whole[:, j].copy()
        first = np.full(n, start + width, dtype=np.int64)  # position of the leading digit
        for d in range(width):  # digit d of the whole part (0 = units)
            row = chars[start + width - d]
            if d == 0:
                row[:] = w % 10 + 48
            else:
                np.multiply(w % 10 + 48, w > 0, out=row, casting="unsafe")
                first -= w > 0
            w //= 10
        neg = np.flatnonzero(negative[:, j])
        chars[first[neg] - 1, neg] = ord("-")
        chars[start + width + 1] = ord(".")
        t = thousandths[:, j]
        chars[start + width + 2] = t // 100 + 48
        chars[start + width + 3] = (t // 10) % 10 + 48
        chars[start + width + 4] = t % 10 + 48
        chars[start:start + width + 5, ~finite[:, j]] = 0
        chars[start + width + 5] = ord(",") if j < m - 1 else ord("\n")
        start += width + 6
    flat = chars.T.ravel()
    return np.compress(flat != 0, flat).tobytes().decode("ascii")


def exceedances_to_csv(rows: Iterable[Mapping[str, Any]], extra_fields: tuple[str, ...] = ()) -> str:
    """Exceedances as CSV: the columns :data:`EXCEEDANCE_FIELDS` plus ``extra_fields``.

    Parameters
    ----------
    rows : iterable of mapping
        :meth:`Exceedance.to_dict` results (with the extra fields, e.g. ``section``, where used).
    extra_fields : tuple of str
        Further columns after the standard ones.

    Returns
    -------
    str
        CSV text with a header line; None is written as an empty cell.
    """
    fields = EXCEEDANCE_FIELDS + tuple(extra_fields)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row.get(k) is None else row[k]) for k in fields})
    return buf.getvalue()


@dataclass(frozen=True)
class Exceedance:
    """One contiguous stretch where a quantity exceeds a tolerance level.

    Attributes
    ----------
    channel : str
        ``"vertical"`` or ``"lateral"``.
    kind : str
        What was compared, e.g. ``"versine_10m"``, ``"mco_62ft"``, ``"sd_200m"``.
    level : str
        Tolerance level name from the line's table (e.g. ``"maintenance"``).
    threshold_mm : float
        The level's limit (absolute value), mm.
    start_m, end_m : float
        First and last point over the limit, m.
    peak_m : float
        Position of the largest absolute value, m.
    peak_mm : float
        Signed value at ``peak_m``, mm.
    """

    channel: str
    kind: str
    level: str
    threshold_mm: float
    start_m: float
    end_m: float
    peak_m: float
    peak_mm: float

    @property
    def length_m(self) -> float:
        """Length of the exceeding stretch, m."""
        return float(self.end_m - self.start_m)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["length_m"] = self.length_m
        return d


@dataclass
class SectionResult:
    """Condition of one station-to-station section for one analysed run.

    Attributes
    ----------
    code : str
        Section code, ``"<from>-<to>"`` in increasing chainage (e.g. ``"S1-S2"``).
    start_m, end_m : float
        Chainage range of the section, m (start < end).
    covered_m : float
        Length of the section for which the run delivered valid estimates, m.
    sd_200m : list of dict
        ``{"start_m", "end_m", "vertical_sd_mm", "lateral_sd_mm"}`` per 200 m segment.
    fra_class : dict
        ``{"vertical": int | None, "lateral": int | None}`` nearest FRA class over the band.
    psd : dict
        ``{"vertical": {...}, "lateral": {...}}`` as returned by ``track.psd.profile_psd``.
    max_abs_versine_mm : dict
        ``{"vertical": float | None, "lateral": float | None}``.
    exceedances : list of Exceedance
    scores : dict or None
        Against a recording-car reference: ``{"vertical": {"rmsd_pct", "cc", "rmse_mm", "n"}, ...}``.
    worst_level : str or None
        Highest tolerance level exceeded in the section, or None.
    """

    code: str
    from_station: str
    to_station: str
    start_m: float
    end_m: float
    covered_m: float = 0.0
    sd_200m: list[dict[str, Any]] = field(default_factory=list)
    fra_class: dict[str, int | None] = field(default_factory=dict)
    psd: dict[str, Any] = field(default_factory=dict)
    max_abs_versine_mm: dict[str, float | None] = field(default_factory=dict)
    exceedances: list[Exceedance] = field(default_factory=list)
    scores: dict[str, Any] | None = None
    worst_level: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["exceedances"] = [e.to_dict() for e in self.exceedances]
        return d
