"""Log v1 reading: accepted variants, the line-length cap and fuzzing (only LogError may escape)."""

from __future__ import annotations

import gzip
import io

import numpy as np
import pytest

from bad_logs.make_corpus import COLUMNS, log_bytes, long_header_file, synthetic_frame
from trackscope.ingest.reader import MAX_LINE_BYTES, LogError, read_log
from trackscope.ingest.validation import load_and_validate, validate_log


@pytest.fixture(scope="module")
def good():
    return synthetic_frame(duration_s=30.0)


def test_plain_and_gzip_give_the_same_frame(good, tmp_path):
    plain = log_bytes(good)
    gz = log_bytes(good, gz=True)
    a = read_log(plain)
    p = tmp_path / "run.csv.gz"
    p.write_bytes(gz)
    b = read_log(p)
    c = read_log(io.BytesIO(gz), name="x.csv.gz")
    assert a.n_rows == b.n_rows == c.n_rows == len(good)
    np.testing.assert_allclose(a.frame["acc_z_g"], good["acc_z_g"], rtol=1e-8)
    for other in (b, c):
        np.testing.assert_array_equal(a.frame.to_numpy(), other.frame.to_numpy())
    assert b.source_name == "run.csv.gz" and c.source_name == "x.csv.gz"


def test_time_kept_as_given_and_relative(good):
    raw = read_log(log_bytes(good))
    np.testing.assert_allclose(raw.frame["time_s"], good["time_s"], rtol=1e-12)
    assert raw.frame["t_s"].iloc[0] == 0.0
    np.testing.assert_allclose(raw.frame["t_s"], good["time_s"] - good["time_s"].iloc[0], atol=1e-9)


def test_comments_crlf_bom_column_order_and_extra_columns(good):
    cols = ["gyro_z_rps", "speed_mps", "acc_x_g", "time_s", "lon_deg", "acc_z_g", "gyro_x_rps",
            "lat_deg", "acc_y_g", "gyro_y_rps"]
    frame = good.copy()
    frame["temperature_c"] = 21.5
    data = log_bytes(frame, columns=cols[:3] + ["temperature_c"] + cols[3:], newline="\r\n", bom=True,
                     comments={"device": "phone-07", "app": "iDRIMS 2.1"})
    raw = read_log(data)
    assert raw.comments == {"device": "phone-07", "app": "iDRIMS 2.1"}
    assert raw.header_line == 3
    assert raw.line_no[0] == 4
    assert list(raw.frame.columns) == COLUMNS + ["t_s"]
    np.testing.assert_allclose(raw.frame["gyro_z_rps"], good["gyro_z_rps"], rtol=1e-8)
    np.testing.assert_allclose(raw.frame["time_s"], good["time_s"], rtol=1e-12)
    assert validate_log(raw).ok


def test_gnss_only_on_fix_rows_and_optional_columns_absent(good):
    raw = read_log(log_bytes(good))
    n_fix = int(good["lat_deg"].notna().sum())
    assert 25 <= n_fix <= 31
    assert int(raw.frame["lat_deg"].notna().sum()) == n_fix
    rep = validate_log(raw)
    assert rep.facts["n_fix"] == n_fix and rep.facts["has_speed"]
    only_speed = read_log(log_bytes(good, columns=COLUMNS[:7] + ["speed_mps"]))
    assert only_speed.frame["lat_deg"].isna().all()
    assert only_speed.present_columns == tuple(COLUMNS[:7] + ["speed_mps"])
    assert validate_log(only_speed).ok


def test_blank_lines_are_skipped_and_line_numbers_stay_physical(good):
    text = log_bytes(good).split(b"\n")
    text.insert(5, b"")
    text.insert(9, b"")
    raw = read_log(b"\n".join(text))
    assert raw.n_rows == len(good)
    assert raw.line_no[4] == 7  # row 4 sits after one blank line: header 1, rows from 2


def test_incomplete_last_line_dropped_with_warning(good):
    data = log_bytes(good)
    cut = data[: data.rstrip(b"\n").rfind(b",")]  # last row loses its last fields, no newline
    raw = read_log(cut)
    assert raw.n_rows == len(good) - 1
    assert any("incomplete" in w for w in raw.warnings)
    assert validate_log(raw).ok


def test_header_cap_reads_only_what_it_needs(tmp_path):
    p = long_header_file(tmp_path / "long_header.csv", size_bytes=4 * 1024 * 1024)

    class Counting(io.RawIOBase):
        """A binary stream that counts what the reader takes from it."""

        def __init__(self, fh):
            self.fh, self.read_bytes = fh, 0

        def readable(self):
            return True

        def read(self, n=-1):
            data = self.fh.read(n)
            self.read_bytes += len(data)
            return data

        def readinto(self, b):
            data = self.read(len(b))
            b[: len(data)] = data
            return len(data)

    with open(p, "rb") as raw:
        counting = Counting(raw)
        with pytest.raises(LogError, match=r"line 1 is longer than 64 KiB"):
            read_log(counting)
    # The reader gave up long before the end of the 4 MiB line (one 1 MiB buffer fill at most).
    assert 0 < counting.read_bytes <= 1024 * 1024 + 2
    assert MAX_LINE_BYTES == 64 * 1024


def test_long_data_line_is_refused(good):
    data = log_bytes(good)
    lines = data.split(b"\n")
    lines[100] = lines[100] + b"9" * (MAX_LINE_BYTES + 10)
    with pytest.raises(LogError, match=r"line 101 is longer than 64 KiB"):
        read_log(b"\n".join(lines))


def test_gzip_bomb_like_long_line_is_refused():
    data = gzip.compress(b"time_s," + b"a" * (8 * 1024 * 1024))
    with pytest.raises(LogError, match="longer than 64 KiB"):
        read_log(data)


def test_missing_file_is_a_log_error(tmp_path):
    with pytest.raises(LogError, match="cannot open"):
        read_log(tmp_path / "nope.csv")


def _only_log_errors(data: bytes) -> bool:
    """True when the bytes were accepted; a refusal must be a one-line LogError, nothing else."""
    try:
        raw = read_log(data)
        validate_log(raw)
    except LogError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg
        return False
    return True


def test_fuzz_random_bytes():
    rng = np.random.default_rng(123)
    for k in range(200):
        n = int(rng.integers(0, 3000))
        data = rng.bytes(n)
        if k % 3 == 0:
            data = gzip.compress(data)[: int(rng.integers(0, n + 30))]
        # random bytes are never a log: refused, not accepted as an empty or odd run
        assert not _only_log_errors(data), k


def test_fuzz_truncations_and_mutations(good):
    rng = np.random.default_rng(7)
    plain = log_bytes(good.iloc[:1500])
    gz = gzip.compress(plain)
    assert _only_log_errors(plain) and _only_log_errors(gz)
    header_end = plain.index(b"\n", plain.index(b"time_s"))
    for _ in range(60):
        cut = int(rng.integers(0, len(plain)))
        accepted = _only_log_errors(plain[:cut])
        if cut <= header_end:
            assert not accepted, cut  # no header, no data: refused
        _only_log_errors(gz[: int(rng.integers(0, len(gz)))])
    alphabet = np.frombuffer(b"0123456789.,-e\n\r#;x\x00\xff ", dtype=np.uint8)
    outcomes = []
    for _ in range(120):
        arr = np.frombuffer(plain, dtype=np.uint8).copy()
        pos = rng.integers(0, arr.size, int(rng.integers(1, 20)))
        arr[pos] = rng.choice(alphabet, pos.size)
        outcomes.append(_only_log_errors(arr.tobytes()))
    # a few flipped characters are sometimes harmless and sometimes fatal: both must happen, so
    # the reader neither refuses every imperfect log nor accepts anything
    assert 0 < sum(outcomes) < len(outcomes), sum(outcomes)


def test_load_and_validate_raises_the_first_error(good):
    f = good.copy()
    for c in ["acc_x_g", "acc_y_g", "acc_z_g"]:
        f[c] *= 9.80665
    with pytest.raises(LogError, match="values look like m/s², not g"):
        load_and_validate(log_bytes(f))
    raw, rep = load_and_validate(log_bytes(good))
    assert rep.ok and raw.n_rows == len(good)
