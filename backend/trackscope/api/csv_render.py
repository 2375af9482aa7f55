"""CSV text of float columns with three decimals, formatted by numpy in a few whole-array passes.

The text is byte for byte what ``"%.3f" % x`` per cell (NaN as an empty cell) gives, i.e. what
:func:`trackscope.results.profile_to_csv` writes, at about a tenth of its CPU time: a 1 km
``profile.csv`` slice (4 001 rows x 6 columns) takes ~1 ms instead of ~13 ms of a worker thread that holds
the GIL, and thus of the event loop, which waits for it (docs/service.md, "Under load").

Exactness: a cell ``x`` is written as ``n / 1000`` with ``n = rint(x * 1000)`` (round half to even, like
``%.3f`` on the exact binary value). For a float32 value (the stored profile columns) ``x * 1000`` is exact
in float64 (24 + 7 significant bits), so ``n`` is exactly what ``%.3f`` rounds to. For any other float64
the product is off by at most half an ulp (< 2**-14 below 2**40), which can change the rounding only next
to a tie: every cell whose ``x * 1000`` lies within 2**-10 of a half-integer, every non-finite cell but NaN
and every cell of 2**40 / 1000 or more is formatted by ``%.3f`` itself.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Rows formatted at once (bounds the temporary character matrix: ~ rows x columns x 10 bytes).
BLOCK_ROWS = 32_768
_LIMIT = float(2**40)
_NEAR_TIE = 2.0**-10


def _cells(v: np.ndarray) -> tuple[int, list]:
    """One column's cells: their width and a function that writes them, right-aligned, into rows
    ``[at, at + width)`` of a ``(characters, cells)`` uint8 matrix and its mask of used characters."""
    nan = np.isnan(v)
    with np.errstate(invalid="ignore", over="ignore"):
        ax = np.abs(v * 1000.0)
        exact = (ax < _LIMIT) & ~(np.abs(ax - np.floor(ax) - 0.5) < _NEAR_TIE)
    n = np.rint(np.where(exact, ax, 0.0)).astype(np.int64)
    whole, frac = np.divmod(n, 1000)
    top = int(whole.max(initial=0))
    if top < 2**31:  # narrower integers divide faster
        whole = whole.astype(np.int32)
    frac = frac.astype(np.int16)
    ndig = np.ones(v.size, dtype=np.int8)
    power = 10
    while power <= top:
        ndig += whole >= power
        power *= 10
    negative = np.signbit(v) & exact
    length = ndig.astype(np.intp) + 4 + negative  # [-]digits.ddd
    length[nan] = 0
    others = {i: "%.3f" % v[i] for i in np.flatnonzero(~nan & ~exact).tolist()}
    width = max([int(length.max(initial=0))] + [len(s) for s in others.values()])

    def write(chars: np.ndarray, used: np.ndarray, at: int) -> None:
        if width == 0:  # every cell NaN
            return
        f = frac
        for k in range(3):  # the decimals, from the right
            f, digit = np.divmod(f, 10)
            chars[at + width - 1 - k] = digit
        w = whole
        for k in range(width - 4):
            w, digit = np.divmod(w, 10)
            chars[at + width - 5 - k] = digit
        chars[at:at + width] += 48  # digits to "0".."9"
        chars[at + width - 4] = 46  # "."
        for k in range(width):
            used[at + k] = length >= width - k
        neg = np.flatnonzero(negative)
        chars[at + width - length[neg], neg] = 45  # "-" just left of the digits
        for i, text in others.items():
            chars[at + width - len(text):at + width, i] = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
            used[at:at + width, i] = np.arange(width) >= width - len(text)

    return width, write


def csv_fixed3(header: Sequence[str], columns: Sequence[np.ndarray]) -> bytes:
    """``header`` and the rows of ``columns`` (equal lengths) as CSV, every cell ``"%.3f"`` or empty for NaN,
    ``\\n`` line ends (see the module docstring)."""
    cols = [np.asarray(c, dtype=np.float64).ravel() for c in columns]
    rows = cols[0].size if cols else 0
    parts = [(",".join(header) + "\n").encode()]
    for start in range(0, rows, BLOCK_ROWS):
        stop = min(rows, start + BLOCK_ROWS)
        cells = [_cells(c[start:stop]) for c in cols]
        total = sum(width + 1 for width, _ in cells)
        chars = np.empty((total, stop - start), dtype=np.uint8)
        used = np.empty((total, stop - start), dtype=bool)
        at = 0
        for j, (width, write) in enumerate(cells):
            write(chars, used, at)
            at += width
            chars[at] = 10 if j == len(cells) - 1 else 44  # newline / comma
            used[at] = True
            at += 1
        parts.append(chars.T[used.T].tobytes())
    return b"".join(parts)
