"""Accuracy assertions of the end-to-end tests: RMSD, CC and gain against a truth, one message.

The bounds are regression bounds (docs/verification.md): each test states the value it measured
beside its bound, which is that value plus a small margin -- RMSD + 2 points, CC - 0.003, gain
no lower than the measured gain - 0.02 and no higher than 1.05 (an estimate that was too small
and becomes right must not fail; one that overshoots is wrong).

Set ``TRACKSCOPE_ACCURACY_LOG=/path/file.jsonl`` to have every check append its scores and bounds
there (before asserting), e.g. to re-measure after an algorithm change or to see how far a
mutation (``scripts/mutation_check.py``) moves them.
"""

from __future__ import annotations

import json
import os

import numpy as np

from trackscope.track.stats import cc, regression_gain, rmsd_pct

#: Margins of a regression bound (docs/verification.md).
RMSD_MARGIN_PCT = 2.0
CC_MARGIN = 0.003
GAIN_MARGIN = 0.02
GAIN_MAX = 1.05


def scores(truth, estimate) -> dict:
    """RMSD % (eq. 3.17), CC (eq. 3.18-3.19) and gain (slope of estimate on truth), NaN pairs ignored."""
    t = np.asarray(truth, dtype=float)
    e = np.asarray(estimate, dtype=float)
    n = int(np.count_nonzero(np.isfinite(t) & np.isfinite(e)))
    return {"rmsd_pct": rmsd_pct(t, e), "cc": cc(t, e), "gain": regression_gain(t, e), "n": n}


def record(label: str, measured: dict, bounds: dict) -> None:
    """Append one line to ``$TRACKSCOPE_ACCURACY_LOG`` when it is set."""
    path = os.environ.get("TRACKSCOPE_ACCURACY_LOG")
    if not path:
        return
    row = {"label": label, "test": os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0],
           "measured": measured, "bounds": bounds}
    with open(path, "a", encoding="utf-8") as fh:
        fh.write(json.dumps(row, default=float) + "\n")


def check_scores(label: str, measured: dict, *, rmsd_max_pct: float, cc_min: float, gain_min: float | None = None,
                 gain_max: float = GAIN_MAX, min_pairs: int = 1) -> dict:
    """Assert precomputed scores (``rmsd_pct``, ``cc``, optionally ``gain``) against their bounds.

    Every violated bound is named in the one assertion message.
    """
    bounds = {"rmsd_max_pct": rmsd_max_pct, "cc_min": cc_min, "gain_min": gain_min, "gain_max": gain_max}
    record(label, measured, bounds)
    problems = []
    if measured.get("n", min_pairs) < min_pairs:
        problems.append(f"only {measured.get('n')} scored pairs (< {min_pairs})")
    r, c = measured["rmsd_pct"], measured["cc"]
    if not (r <= rmsd_max_pct):  # NaN fails too
        problems.append(f"RMSD {r:.2f} % > {rmsd_max_pct} %")
    if not (c >= cc_min):
        problems.append(f"CC {c:.4f} < {cc_min}")
    if gain_min is not None:
        g = measured["gain"]
        if not (gain_min <= g <= gain_max):
            problems.append(f"gain {g:.4f} outside [{gain_min}, {gain_max}]")
    assert not problems, f"{label}: " + "; ".join(problems)
    return measured


def check_accuracy(label: str, truth, estimate, *, rmsd_max_pct: float, cc_min: float,
                   gain_min: float | None = None, gain_max: float = GAIN_MAX, min_pairs: int = 1) -> dict:
    """Score ``estimate`` against ``truth`` and assert the bounds (see :func:`check_scores`).

    Returns
    -------
    dict
        The scores (``rmsd_pct``, ``cc``, ``gain``, ``n``).
    """
    return check_scores(label, scores(truth, estimate), rmsd_max_pct=rmsd_max_pct, cc_min=cc_min,
                        gain_min=gain_min, gain_max=gain_max, min_pairs=min_pairs)
