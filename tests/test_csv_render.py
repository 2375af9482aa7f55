"""The numpy CSV renderer of profile.csv writes byte for byte what the reference formatter writes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from trackscope.api.csv_render import BLOCK_ROWS, csv_fixed3
from trackscope.results import PROFILE_COLUMNS, profile_to_csv

#: Ties at the third decimal, signed zeros, tiny/huge/non-finite values, and magnitudes around the limits.
SPECIAL = np.array([0.0, -0.0, -0.0001, 0.0005, -0.0005, 0.0015, 0.0625, -0.0625, 2.5e-4, 1e-3, 0.9995, -0.9995,
                    999.9995, 1e9, -1e9, 1.1e9, 1.0995e9, 1e15, -1e20, np.inf, -np.inf, np.nan, 5e-324, 1e308,
                    -1e308, 0.1, 0.125, -12345.6785, 123456789.0125, 9.9995, 99.9995, 0.0004999, 1e-7])


def _same(cols: list[np.ndarray]) -> None:
    frame = pd.DataFrame(dict(zip(PROFILE_COLUMNS, cols)))
    assert csv_fixed3(PROFILE_COLUMNS, cols) == profile_to_csv(frame).encode()


def test_profile_slice_like_the_service():
    rng = np.random.default_rng(1)
    n = 4001
    cols = [5000 + 0.25 * np.arange(n), np.full(n, 80.0)] + [
        (rng.standard_normal(n) * 10).astype(np.float32).astype(float) for _ in range(4)]
    cols[2][100:300] = np.nan
    _same(cols)


@pytest.mark.parametrize("seed", range(4))
def test_hard_values(seed):
    rng = np.random.default_rng(seed)
    for _ in range(60):
        k = int(rng.integers(1, 120))
        cols = []
        for mode in rng.integers(0, 6, size=len(PROFILE_COLUMNS)):
            if mode == 0:
                c = rng.standard_normal(k) * 10.0 ** rng.integers(-4, 10)
            elif mode == 1:
                c = (rng.standard_normal(k) * 1000).astype(np.float32).astype(float)
            elif mode == 2:
                c = rng.choice(SPECIAL, k)
            elif mode == 3:  # near and at ties of float64 values
                c = np.round(rng.standard_normal(k) * 100, 4) + rng.choice([0.0, 5e-4, -5e-4], k)
            elif mode == 4:
                c = rng.integers(-10**6, 10**6, k) / 2000.0
            else:
                c = rng.uniform(-1e6, 1e6, k).astype(np.float32).astype(float)
            cols.append(c)
        _same(cols)


def test_empty_and_all_nan_and_blocks():
    _same([np.zeros(0) for _ in PROFILE_COLUMNS])
    _same([np.full(3, np.nan) for _ in PROFILE_COLUMNS])
    n = BLOCK_ROWS + 7  # more than one block
    _same([np.arange(n) * 0.25 + 0.125 * j for j in range(len(PROFILE_COLUMNS))])


def test_profile_csv_of_stored_results(service_db):
    """The service's profile.csv text (whole run, a slice, a slice off the grid's points) is the reference
    formatter's text of the same stored frame (SQLite and PostgreSQL)."""
    from trackscope.api.bench_load import store_analysed_run
    from trackscope.api.profiles import profile_csv, profile_frame
    from trackscope.db import models as m
    from trackscope.db.session import session_scope

    run_id = store_analysed_run(service_db, length_km=1.0, seed=3)
    with session_scope(service_db) as db:
        an = db.get(m.Run, run_id).current_analysis
        for lo, hi in ((None, None), (100.0, 350.0), (0.1, 0.9), (990.0, None), (2000.0, 3000.0)):
            assert profile_csv(db, an, lo, hi) == profile_to_csv(profile_frame(db, an, lo, hi)).encode(), (lo, hi)
