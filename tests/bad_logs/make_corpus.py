"""Synthetic log v1 files and the bad-input corpus.

``synthetic_frame`` builds a plausible recording (a train accelerating, cruising,
braking and stopping, with track-like vibration, a tilted iOS phone and 1 Hz GNSS);
``log_bytes`` writes it as log v1 text.  ``build_corpus(directory)`` writes every bad
file listed in :data:`CASES` (generated, so the repository holds only this script
and a few tiny hand-written files).

Run ``python tests/bad_logs/make_corpus.py OUTDIR`` to write the corpus for a look.
"""

from __future__ import annotations

import gzip
import sys
from pathlib import Path

import numpy as np
import pandas as pd

G0 = 9.80665
COLUMNS = ["time_s", "acc_x_g", "acc_y_g", "acc_z_g", "gyro_x_rps", "gyro_y_rps", "gyro_z_rps",
           "lat_deg", "lon_deg", "speed_mps"]


def speed_profile(t_s: np.ndarray, v_max: float = 20.0, acc: float = 0.6, stop_s: float = 5.0) -> np.ndarray:
    """Stand ``stop_s``, accelerate at ``acc`` to ``v_max``, cruise, brake, stand ``stop_s`` (m/s)."""
    t = t_s - t_s[0]
    dur = t[-1]
    ramp = v_max / acc
    run = max(dur - 2 * stop_s, 1e-9)
    ramp = min(ramp, run / 2)
    vtop = acc * ramp
    v = np.where(t < stop_s, 0.0, np.minimum(vtop, acc * (t - stop_s)))
    v = np.minimum(v, np.maximum(0.0, acc * (dur - stop_s - t)))
    return np.clip(v, 0.0, None)


def synthetic_frame(
    duration_s: float = 60.0,
    fs_hz: float = 100.0,
    *,
    convention: str = "ios",
    roll_deg: float = 2.0,
    pitch_deg: float = -3.0,
    v_max: float = 20.0,
    seed: int = 1,
    gnss: bool = True,
    t0_s: float = 1000.0,
    jitter_s: float = 0.0,
    stop_s: float = 5.0,
    yaw_deg: float = 0.0,
) -> pd.DataFrame:
    """A plausible log v1 recording as a DataFrame (device axes = default flat mounting, tilted).

    The truth travels along a straight line heading north-east from (35.0 N, 139.0 E); the
    longitudinal acceleration is the derivative of :func:`speed_profile`; vertical and lateral
    vibration are band-limited noise (~0.3 m/s^2 rms). Roll is right side down +, pitch nose up +.
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    if jitter_s:
        t = t + rng.uniform(-jitter_s, jitter_s, n)
        t[0] = 0.0
        t = np.maximum.accumulate(t)
    v = speed_profile(t, v_max=v_max, stop_s=stop_s)
    a_lon = np.gradient(v, t)
    moving = (v > 0.1).astype(float)

    def vib(scale: float) -> np.ndarray:
        x = rng.standard_normal(n)
        k = np.ones(5) / 5
        return scale * np.convolve(x, k, mode="same") * np.sqrt(5) * moving

    a_vert = vib(0.3)
    a_lat = vib(0.2)
    # Kinematic acc in vehicle axes -> specific force (vehicle) -> device axes (tilted).
    f_veh = np.column_stack([a_lat, a_lon, a_vert + G0]) / G0
    r, p = np.radians(roll_deg), np.radians(pitch_deg)
    # Device axes expressed in vehicle axes: the device is pitched nose-up by p (about lateral),
    # then rolled right-side-down by r (about its forward axis).
    rp = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rr = np.array([[np.cos(r), 0, np.sin(r)], [0, 1, 0], [-np.sin(r), 0, np.cos(r)]])
    y = np.radians(yaw_deg)  # device forward axis turned left (seen from above) by yaw_deg
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    dev_in_veh = rz @ rp @ rr  # columns: device axes in vehicle coordinates
    f_dev = f_veh @ dev_in_veh  # (vehicle -> device): f_dev = dev_in_veh.T @ f_veh
    sign = -1.0 if convention == "ios" else 1.0
    acc = sign * f_dev + rng.normal(0, 0.002, (n, 3))
    gyro = np.column_stack([vib(0.01), vib(0.01), vib(0.01)]) + rng.normal(0, 0.002, (n, 3))
    frame = pd.DataFrame({"time_s": t + t0_s})
    for i, c in enumerate(["acc_x_g", "acc_y_g", "acc_z_g"]):
        frame[c] = acc[:, i]
    for i, c in enumerate(["gyro_x_rps", "gyro_y_rps", "gyro_z_rps"]):
        frame[c] = gyro[:, i]
    frame["lat_deg"] = np.nan
    frame["lon_deg"] = np.nan
    frame["speed_mps"] = np.nan
    if gnss:
        dist = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        fix = np.flatnonzero(np.diff(np.floor(t)) > 0) + 1
        fix = np.concatenate([[0], fix])
        north = dist[fix] / np.sqrt(2)
        east = dist[fix] / np.sqrt(2)
        frame.loc[fix, "lat_deg"] = 35.0 + north / 111_195.0
        frame.loc[fix, "lon_deg"] = 139.0 + east / (111_195.0 * np.cos(np.radians(35.0)))
        frame.loc[fix, "speed_mps"] = np.clip(v[fix] + rng.normal(0, 0.1, fix.size), 0, None)
    return frame


def true_distance_m(frame: pd.DataFrame, v_max: float = 20.0) -> np.ndarray:
    """The distance the synthetic train really travelled at each row, m."""
    t = frame["time_s"].to_numpy()
    v = speed_profile(t, v_max=v_max)
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])


def log_bytes(frame: pd.DataFrame, *, comments: dict | None = None, newline: str = "\n",
              columns: list[str] | None = None, gz: bool = False, bom: bool = False) -> bytes:
    """Write ``frame`` as log v1 text (empty GNSS cells off fixes)."""
    cols = columns or [c for c in COLUMNS if c in frame.columns]
    head = "".join(f"# {k}: {v}{newline}" for k, v in (comments or {}).items())
    body = frame[cols].to_csv(index=False, lineterminator=newline, float_format="%.9g", na_rep="")
    data = (head + body).encode("utf-8")
    if bom:
        data = b"\xef\xbb\xbf" + data
    return gzip.compress(data, mtime=0) if gz else data


def _good(**kw) -> pd.DataFrame:
    return synthetic_frame(duration_s=kw.pop("duration_s", 40.0), **kw)


def _cases() -> list[tuple[str, str, str, object]]:
    """(file name, 'error'|'warning'|'ok', expected message fragment, bytes or callable)."""
    good = _good()
    cases: list[tuple[str, str, str, object]] = []
    add = lambda *c: cases.append(c)  # noqa: E731
    text = log_bytes(good)
    add("empty.csv", "error", "the file is empty", b"")
    add("header_only.csv", "error", "no data rows after the header", text.split(b"\n", 1)[0] + b"\n")
    add("comments_only.csv", "error", "no header line", b"# device: phone\n# note: x\n")
    add("missing_column.csv", "error", "column acc_z_g missing", log_bytes(good.drop(columns="acc_z_g")))
    f = good.copy().astype(object)
    f.loc[1233, "acc_x_g"] = "abc"
    add("non_numeric.csv", "error", "non-numeric value 'abc' in column acc_x_g at line 1235", log_bytes(f))
    f = good.copy()
    f.loc[500, "gyro_y_rps"] = np.nan
    add("nan_cell.csv", "error", "gyro_y_rps has no value (empty or NaN) at line 502", log_bytes(f))
    lines = text.split(b"\n")
    lines[301] = lines[301].replace(lines[301].split(b",")[2], b"inf", 1)
    add("inf_cell.csv", "error", "acc_y_g is infinite at line 302", b"\n".join(lines))
    f = good.copy()
    f.loc[1233, "time_s"] = f.loc[1230, "time_s"]
    add("decreasing_time.csv", "error", "time_s decreases at line 1235", log_bytes(f))
    f = good.copy()
    f.loc[100:199, "time_s"] = f.loc[99, "time_s"]  # a frozen clock: 100 repeats > 1 %
    add("duplicated_time_many.csv", "error", "time_s repeats on", log_bytes(f))
    f = good.copy()
    f.loc[1000, "time_s"] = f.loc[999, "time_s"]
    add("duplicated_time_one.csv", "warning", "time_s repeats on 1 line(s) (first at line 1002)", log_bytes(f))
    add("rate_10hz.csv", "error", "sample rate 10 Hz is below the 50 Hz minimum",
        log_bytes(synthetic_frame(duration_s=60, fs_hz=10)))
    add("rate_2000hz.csv", "error", "above the 1000 Hz maximum",
        log_bytes(synthetic_frame(duration_s=11, fs_hz=2000)))
    f = good.copy()
    for c in ["acc_x_g", "acc_y_g", "acc_z_g"]:
        f[c] *= G0
    add("mps2_not_g.csv", "error", "values look like m/s², not g", log_bytes(f))
    f = good.copy()
    f["time_s"] = (f["time_s"] * 1000.0).round(3)
    add("time_in_ms.csv", "error", "time_s looks like milliseconds", log_bytes(f))
    f = _good(duration_s=90.0)
    f["speed_mps"] *= 3.6
    add("speed_in_kmh.csv", "error", "speed_mps looks like km/h, not m/s", log_bytes(f))
    add("no_gnss.csv", "error", "no GNSS speed and no distance reference: cannot place the run",
        log_bytes(_good(gnss=False)))
    add("no_gnss_columns.csv", "error", "no GNSS speed and no distance reference",
        log_bytes(good, columns=COLUMNS[:7]))
    f = _good(duration_s=90.0)
    f["speed_mps"] = np.where(f["speed_mps"].notna(), 0.0, np.nan)
    add("gnss_speed_zero.csv", "warning", "speed_mps is ignored and the speed is taken from the positions",
        log_bytes(f))
    f2 = f.copy()
    f2["lat_deg"] = np.nan
    f2["lon_deg"] = np.nan
    add("gnss_speed_zero_no_pos.csv", "error", "speed_mps looks broken", log_bytes(f2))
    add("never_moving.csv", "error", "the train never moves", log_bytes(_good(v_max=0.0)))
    add("truncated.csv.gz", "error", "the gzip data is truncated", log_bytes(good, gz=True)[:20_000])
    rng = np.random.default_rng(7)
    add("binary_junk.bin", "error", "not UTF-8 text", bytes([0x89, 0xff, 0xfe]) + rng.bytes(5000))
    add("binary_nul.bin", "error", "binary data", text[:3000] + b"\x00\x00\x01\x02" + rng.bytes(100))
    add("semicolons.csv", "error", "separated by semicolons", text.replace(b",", b";"))
    add("headerless.csv", "error", "the header line is missing", text.split(b"\n", 1)[1])
    add("bad_field_count.csv", "error", "line 10 has 11 fields; the header has 10",
        text.replace(lines[9], lines[9] + b",1", 1))
    f = good.copy()
    f.loc[2000:, "time_s"] += 3.0
    add("gap_3s.csv", "warning", "time gap of 3.0 s at line 2002", log_bytes(f))
    f = good.copy()
    fix = f["speed_mps"].notna() & (f["time_s"] - f["time_s"].iloc[0]).between(12, 32)
    f.loc[fix, ["lat_deg", "lon_deg", "speed_mps"]] = np.nan
    add("gnss_outage_20s.csv", "warning", "GNSS outage of 22.0 s from line 1102", log_bytes(f))
    f = good.copy()
    f.loc[f["acc_z_g"] < -1.05, "acc_z_g"] = -1.05  # a made-up ±1.05 g range: saturates on bumps
    add("clipped.csv", "warning", "acc_z_g looks clipped at -1.050 g", log_bytes(f))
    f = good.copy()
    f[["lat_deg", "lon_deg", "speed_mps"]] = f[["lat_deg", "lon_deg", "speed_mps"]].ffill()
    add("gnss_copied_on_every_row.csv", "warning", "GNSS values are repeated on", log_bytes(f))
    add("long_stop.csv", "warning", "long stops of 2.1 min at line 2; 2.1 min at line",
        log_bytes(synthetic_frame(duration_s=300.0, stop_s=125.0)))
    f = _good(duration_s=120.0)
    rel = f["time_s"] - f["time_s"].iloc[0]
    f.loc[f["speed_mps"].notna() & rel.between(20, 100), ["lat_deg", "lon_deg", "speed_mps"]] = np.nan
    add("gnss_outage_82s.csv", "warning", "exceeds 60 s: only the first and last 30 s are analysed", log_bytes(f))
    f = good.copy()
    rel = f["time_s"] - f["time_s"].iloc[0]
    f.loc[rel.between(10, 30), "gyro_z_rps"] -= 0.07  # a right-hand curve (20 m/s on R 300 m) ...
    for c in ["gyro_x_rps", "gyro_y_rps", "gyro_z_rps"]:
        f[c] = np.degrees(f[c])  # ... logged in deg/s
    add("gyro_deg_per_s.csv", "warning", "they look like deg/s, not rad/s", log_bytes(f))
    f = good.copy()
    f["acc_z_g"] += 1.0  # an iOS "user acceleration" export: gravity removed
    f[["acc_x_g", "acc_y_g"]] -= f[["acc_x_g", "acc_y_g"]].mean()
    add("gravity_removed.csv", "error", "the acceleration looks gravity-free", log_bytes(f))
    f = good.copy()
    f.loc[f["lat_deg"].notna().idxmax(), "lat_deg"] = 135.0
    add("lat_out_of_range.csv", "error", "lat_deg 135 is out of range at line 2", log_bytes(f))
    f = good.copy()
    f.loc[f.index[f["lon_deg"].notna()][3], "lon_deg"] = np.nan
    add("lat_without_lon.csv", "warning", "1 fix(es) with only one of lat_deg/lon_deg", log_bytes(f))
    add("utf16.csv", "error", "the file is UTF-16 text", text[:5000].decode().encode("utf-16"))
    f = good.copy()
    f["time_s"] = (f["time_s"] * 1e9).round()
    add("time_in_ns.csv", "error", "time_s looks like nanoseconds", log_bytes(f))
    add("cr_line_ends.csv", "error", "not CR alone", text[:20000].replace(b"\n", b"\r"))
    return cases


CASES = _cases()


def long_header_file(path: Path, size_bytes: int = 4 * 1024 * 1024) -> Path:
    """A file whose 'header' is one line of ``size_bytes`` without a line end (streamed)."""
    with open(path, "wb") as fh:
        fh.write(b"time_s,acc_x_g")
        block = b",x" * 32768
        written = 14
        while written < size_bytes:
            fh.write(block)
            written += len(block)
        fh.write(b"\n1,2\n")
    return path


def build_corpus(directory: Path) -> list[tuple[Path, str, str]]:
    """Write the generated bad files into ``directory``; returns (path, kind, message fragment)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for name, kind, fragment, content in CASES:
        p = directory / name
        p.write_bytes(content if isinstance(content, bytes) else content())
        out.append((p, kind, fragment))
    return out


if __name__ == "__main__":  # pragma: no cover
    target = Path(sys.argv[1] if len(sys.argv) > 1 else "bad_logs_out")
    for p, kind, frag in build_corpus(target):
        print(f"{p.name:32s} {kind:8s} {frag}")
