"""Bounded memory: logs and references are parsed as a stream, with caps on text and rows.

The bombs are built as multi-member gzip files (one compressed 1 MiB member repeated), which
inflate to 1000 MiB from about 1 MB in a few milliseconds.  Peak memory is measured in a child
process (``ru_maxrss`` after the imports against the end), so the test's own data do not count.
"""

from __future__ import annotations

import gzip
import json
import subprocess
import sys

import pytest

from bad_logs.make_corpus import log_bytes, synthetic_frame
from trackscope.ingest.limits import LOG_LIMITS, REFERENCE_LIMITS, ReadLimits
from trackscope.ingest.reader import LogError, read_log
from trackscope.ingest.reference import ReferenceError, load_reference

LOG_HEADER = b"time_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_rps,gyro_y_rps,gyro_z_rps,lat_deg,lon_deg,speed_mps\n"
REF_HEADER = (b"# line: DEMO\nchainage_m,left_level_versine_mm,right_level_versine_mm,"
              b"left_alignment_versine_mm,right_alignment_versine_mm\n")


def _bomb(header: bytes, row: bytes, mib: int) -> bytes:
    """``header`` + ``mib`` MiB of ``row`` repeated, gzip (multi-member)."""
    member = gzip.compress(row * (2**20 // len(row)), compresslevel=9)
    return gzip.compress(header) + member * mib


def _measure(code: str) -> dict:
    """Run ``code`` (which sets ``result``) in a child; return its result and peak RSS growth, MB."""
    script = f"""
import json, resource, sys, time
import trackscope.ingest.validation, trackscope.ingest.reference  # imports are not the upload's cost
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
{code}
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({{"result": result, "growth_mb": (peak - base) / 1024, "seconds": time.perf_counter() - t0}}))
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def bombs(tmp_path_factory):
    d = tmp_path_factory.mktemp("bombs")
    paths = {
        # a header and 1000 MiB of valid short rows: the row cap trips first
        "rows": _bomb(LOG_HEADER, b"0.01,0.0,0.0,-1.0,0.0,0.0,0.0,,,\n", 1000),
        # 1000 MiB of 60 kB rows whose bulk is an unknown column: the text cap trips first
        "wide": _bomb(LOG_HEADER.rstrip(b"\n") + b",note\n",
                      b"0.01,0.0,0.0,-1.0,0.0,0.0,0.0,,,," + b"x" * 60_000 + b"\n", 1000),
        "reference": _bomb(REF_HEADER, b"0.25,0.0,0.0,0.0,0.0\n", 1000),
    }
    out = {}
    for name, data in paths.items():
        p = d / f"{name}.csv.gz"
        p.write_bytes(data)
        out[name] = p
    return out


def test_bombs_are_small_files(bombs):
    assert all(p.stat().st_size < 4 * 2**20 for p in bombs.values())


@pytest.mark.parametrize("kind, message", [
    ("rows", f"more than {LOG_LIMITS.max_rows:,} data rows"),
    ("wide", f"larger than {LOG_LIMITS.max_inflated_bytes / 2**20:g} MiB of text"),
])
def test_log_bomb_is_refused_with_bounded_memory(bombs, kind, message):
    got = _measure(f"""
from trackscope.ingest.reader import LogError
from trackscope.ingest.validation import load_and_validate
try:
    load_and_validate({str(bombs[kind])!r})
    result = "accepted"
except LogError as exc:
    result = str(exc)
""")
    assert message in got["result"]
    # issue 11: one upload, bombs included, raises peak RSS by < 300 MB (measured: 173 MB for the
    # row bomb, which holds 1.5 M parsed rows when it is refused)
    assert got["growth_mb"] < 300, got


def test_reference_bomb_is_refused_with_bounded_memory(bombs):
    got = _measure(f"""
from trackscope.ingest.reference import ReferenceError, load_reference
try:
    load_reference({str(bombs["reference"])!r})
    result = "accepted"
except ReferenceError as exc:
    result = str(exc)
""")
    assert f"more than {REFERENCE_LIMITS.max_rows:,} data rows" in got["result"]
    assert got["growth_mb"] < 300, got


def test_caps_apply_while_streaming_and_are_settings():
    data = log_bytes(synthetic_frame(duration_s=20.0))  # 2000 rows
    raw = read_log(data, limits=ReadLimits(max_inflated_bytes=len(data), max_rows=2000))
    assert raw.n_rows == 2000
    with pytest.raises(LogError, match="more than 1,999 data rows"):
        read_log(data, limits=ReadLimits(max_inflated_bytes=len(data), max_rows=1999))
    with pytest.raises(LogError, match="larger than"):
        read_log(gzip.compress(data), limits=ReadLimits(max_inflated_bytes=len(data) - 1, max_rows=10**6))
    with pytest.raises(ValueError):
        ReadLimits(max_inflated_bytes=0, max_rows=1)


def test_reference_caps(tmp_path):
    rows = "".join(f"{0.25 * i:.2f},0.1,0.2,0.3,0.4\n" for i in range(400))
    text = REF_HEADER.decode() + rows
    ref = load_reference(text, limits=ReadLimits(max_inflated_bytes=10**6, max_rows=400))
    assert ref.chainage_m.size == 400
    with pytest.raises(ReferenceError, match="more than 399 data rows"):
        load_reference(text, limits=ReadLimits(max_inflated_bytes=10**6, max_rows=399))
    with pytest.raises(ReferenceError, match="larger than"):
        load_reference(gzip.compress(text.encode()), limits=ReadLimits(max_inflated_bytes=1000, max_rows=10**6))
