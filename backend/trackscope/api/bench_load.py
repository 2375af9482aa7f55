"""Load and memory benchmarks of the web service (issue 11 targets): ``trackscope bench load`` and
``trackscope bench memory``. Commands that print measured numbers, not tests.

``load``: a real ``trackscope serve`` (SQLite by default, or ``--database-url``) with a stored 20 km
analysed run and 60 listed runs. Readers loop over the runs list (``limit=50``) and 1 km ``profile.csv``
slices, each with the API key of its group of 10. First 8 readers (the peak), then 200 readers, while a
prober times ``/api/v1/health`` every 0.1 s, an administrator lists jobs every second and 20 uploads
are made. Readers honour ``Retry-After`` unless ``--ignore-retry-after``.

The health target (p99 < 200 ms) is judged on the time from just before the request is sent until the
answer's last byte has *arrived* at the prober's socket (the kernel's receive timestamp,
``SO_TIMESTAMPNS``; :class:`_Prober`), not on the time until the prober process has read it. The prober is a
process of its own (no GIL shared with the readers), but it shares the 2 cores with the readers' processes,
the server and other work: after the answer has arrived it waits to be scheduled, 3-4 ms at the median and
120-300 ms at p99 at 200 readers (measured 2026-12-17, docs/service.md), a delay of the load generator
that a health checker on a host of its own does not have. Nothing of the server is left out: the time
from the request's arrival through the accept queue, parsing, the event loop, the GIL and the scheduling
of the server's own threads until its answer is written is all in it. What a remote checker adds, the
network and its own client (httpx: ~1 ms per request on an idle core), is not in either figure; both are
printed.

``memory``: the server's peak resident memory growth (``VmHWM`` after resetting it through
``/proc/<pid>/clear_refs``) for single uploads: a gzip bomb run log, a gzip bomb reference, and a large
valid log; and the resident memory left afterwards.

The load generator (:func:`run_phase`) is also what ``tests/test_load.py`` drives, with smaller numbers.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import gzip
import hashlib
import multiprocessing
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import pandas as pd

from trackscope.auth.accounts import create_api_key
from trackscope.config import service_settings
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import migrate, session_scope
from trackscope.net import free_port
from trackscope.pipeline import AnalysisOptions, AnalysisResult
from trackscope.worker import jobs

TRACKSCOPE = str(Path(sys.executable).with_name("trackscope"))
#: Readers per API key.
CLIENTS_PER_KEY = 10
#: Readers per load-generator process.
READERS_PER_PROCESS = 50


# ---------------------------------------------------------------------------------------------- data
def store_analysed_run(db_url: str, length_km: float = 20.0, seed: int = 0) -> int:
    """Store a run with synthetic results on the 0.25 m grid (through the worker's result writer)."""
    n = int(length_km * 1000 / 0.25) + 1
    d = 0.25 * np.arange(n)
    rng = np.random.default_rng(seed)
    prof = pd.DataFrame({"distance_m": d, "speed_kmh": np.full(n, 80.0),
                         **{c: rng.standard_normal(n) for c in ("vertical_mm", "lateral_mm", "vertical_versine_mm",
                                                                 "lateral_versine_mm")}})
    run_id = store_run_row(db_url, f"synthetic-{seed}".encode())
    token = jobs.claim(run_id, url=db_url)
    jobs.write_results(run_id, token, AnalysisResult(profile=prof, referenced=False), inputs_hash="bench",
                       options=AnalysisOptions(), reference_id=None, started_at=m.utcnow(), trigger="bench", url=db_url)
    return run_id


def store_run_row(db_url: str, data: bytes, name: str = "bench.csv") -> int:
    """Store a queued run whose raw file is ``data`` (never analysed: a row for the listings)."""
    fd, tmp = tempfile.mkstemp()
    os.write(fd, data)
    os.close(fd)
    with session_scope(db_url) as db:
        run, _ = repo.add_run(db, tmp_path=Path(tmp), sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
                              filename=name, metadata={}, uploaded_by="bench")
        return run.id


def api_keys(db_url: str, n: int, role: str) -> list[str]:
    with session_scope(db_url) as db:
        return [create_api_key(db, f"bench-{role}-{i}", role)[1] for i in range(n)]


def upload_variants(log: bytes, n: int) -> list[bytes]:
    """``n`` distinct uploads of one recording (a comment line names the copy, so each is a new run)."""
    text = gzip.decompress(log) if log[:2] == b"\x1f\x8b" else log
    return [f"# bench copy: {i}\n".encode() + text for i in range(n)]


# ---------------------------------------------------------------------------------------------- load
@dataclass
class Sample:
    kind: str
    status: int  # 0: transport error / timeout
    latency_s: float
    end_s: float  # since the phase's start
    retry_after: str | None = None
    #: Until the answer's last byte arrived at the prober's socket (kernel timestamp; probers only).
    wire_s: float | None = None


@dataclass
class PhaseResult:
    clients: int
    duration_s: float
    samples: list[Sample] = field(default_factory=list)
    uploads: list[tuple[int, int | None]] = field(default_factory=list)  # (status, run id)
    load_average: tuple[float, float] = (0.0, 0.0)  # 1-min load average before, after

    def of(self, kind: str) -> list[Sample]:
        return [s for s in self.samples if s.kind == kind]

    def statuses(self, kind: str = "read") -> Counter:
        return Counter(s.status for s in self.of(kind))

    def good_per_s(self) -> float:
        """2xx answers per second completed within the phase's duration."""
        return sum(1 for s in self.of("read") if 200 <= s.status < 300 and s.end_s <= self.duration_s) / self.duration_s

    def latency_ms(self, kind: str, q: float, status: int | None = None, wire: bool = False) -> float | None:
        """Quantile ``q`` of the latencies of ``kind``, ms; ``wire``: until the answer arrived at the
        prober's socket (:class:`_Prober`), where measured."""
        values = [(s.wire_s if wire and s.wire_s is not None else s.latency_s) for s in self.of(kind)
                  if status is None or s.status == status]
        return float(np.quantile(values, q) * 1000) if values else None


def read_paths(run_id: int, length_m: float, rng: random.Random):
    """Alternating runs list and random 1 km profile.csv slices."""
    i = 0
    while True:
        i += 1
        if i % 2:
            yield "/api/v1/runs?limit=50"
        else:
            start = rng.uniform(0, max(0.0, length_m - 1000))
            yield f"/api/v1/runs/{run_id}/profile.csv?from_m={start:.2f}&to_m={start + 1000:.2f}"


async def _reader(http, key, paths, start, deadline, out, honour_retry_after):
    while time.monotonic() < deadline:
        t0 = time.monotonic()
        try:
            r = await http.get(next(paths), headers={"X-API-Key": key})
            await r.aread()
            status, retry = r.status_code, r.headers.get("retry-after")
        except httpx.HTTPError:
            status, retry = 0, None
        now = time.monotonic()
        out.append(Sample("read", status, now - t0, now - start, retry))
        if status in (429, 503) and honour_retry_after:
            await asyncio.sleep(min(float(retry or 1), 10.0))


#: ``SO_TIMESTAMPNS`` (Linux): the kernel stamps each received segment with the time it arrived.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


class _Prober:
    """One keep-alive HTTP/1.1 connection that times GET requests twice: until the answer is read by this
    process (``latency_s``), and until its last byte *arrived* at this host's socket (``wire_s``, from the
    kernel's receive timestamp, ``SO_TIMESTAMPNS``; None where the platform has none).

    ``wire_s`` is what a health checker on a host of its own sees (less the network): the load generator
    shares the 2 cores with the server, and on the oversubscribed machine the prober process itself waits
    to be scheduled after the answer has arrived (measured on 2026-12-17 at 200 readers: 3-4 ms at the
    median, 120-300 ms at p99; docs/service.md). ``wire_s`` starts before the request is sent and ends when
    the kernel has the whole answer, so everything the server does is in it: the accept queue, parsing, the
    event loop, the GIL, its threads, and the scheduling of its own process."""

    def __init__(self, base: str, headers: dict):
        self.host, port = base.split("//", 1)[1].rsplit(":", 1)
        self.port = int(port)
        self.request = (f"GET {{path}} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n"
                        + "".join(f"{k}: {v}\r\n" for k, v in headers.items()) + "\r\n")
        self.sock: socket.socket | None = None

    def _connect(self) -> socket.socket:
        s = socket.create_connection((self.host, self.port), timeout=60)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:
            pass
        return s

    def get(self, path: str) -> tuple[int, float, float | None]:
        """(status, latency_s, wire_s) of one GET; status 0 on a transport error (the connection is renewed)."""
        t0_wall, t0 = time.time(), time.monotonic()
        try:
            if self.sock is None:
                self.sock = self._connect()
            self.sock.sendall(self.request.format(path=path).encode())
            buf, arrived, need, status = b"", None, None, 0
            while need is None or len(buf) < need:
                data, ancillary, _, _ = self.sock.recvmsg(65536, 256)
                if not data:
                    raise ConnectionError("connection closed")
                for level, kind, value in ancillary:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        sec, nsec = struct.unpack("qq", value[:16])
                        arrived = sec + nsec * 1e-9
                buf += data
                if need is None and b"\r\n\r\n" in buf:
                    head = buf.split(b"\r\n\r\n", 1)[0]
                    status = int(head.split(b" ", 2)[1])
                    length = 0
                    for line in head.split(b"\r\n")[1:]:
                        name, _, value = line.partition(b":")
                        if name.strip().lower() == b"content-length":
                            length = int(value)
                    need = len(head) + 4 + length
        except (OSError, ValueError, IndexError):
            if self.sock is not None:
                self.sock.close()
            self.sock = None
            return 0, time.monotonic() - t0, None
        latency = time.monotonic() - t0
        return status, latency, (None if arrived is None else min(latency, max(0.0, arrived - t0_wall)))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


def _probe(conn, base: str, kind: str, path: str, headers: dict, interval_s: float, duration_s: float) -> None:
    """Time ``path`` every ``interval_s`` in a process of its own (the readers' event loop would otherwise
    add its own delays to the figures), with :class:`_Prober`; sends the samples back through ``conn``."""
    out = []
    start = time.monotonic()
    prober = _Prober(base, headers)
    while time.monotonic() - start < duration_s:
        t0 = time.monotonic()
        status, latency, wire = prober.get(path)
        out.append(Sample(kind, status, latency, time.monotonic() - start, wire_s=wire))
        time.sleep(max(0.0, interval_s - (time.monotonic() - t0)))
    prober.close()
    conn.send(out)
    conn.close()


def _start_probe(*args) -> tuple:
    ctx = multiprocessing.get_context("fork")
    here, there = ctx.Pipe()
    proc = ctx.Process(target=_probe, args=(there, *args), daemon=True)
    proc.start()
    return proc, here


async def _uploader(http, key, files, start, duration_s, out, results):
    for i, data in enumerate(files):
        await asyncio.sleep(max(0.0, start + duration_s * i / len(files) - time.monotonic()))
        t0 = time.monotonic()
        try:
            r = await http.post("/api/v1/runs", headers={"X-API-Key": key}, timeout=600,
                                files={"file": (f"load-{i}.csv", data)})
            status, run_id = r.status_code, (r.json().get("id") if r.status_code in (200, 201) else None)
        except httpx.HTTPError:
            status, run_id = 0, None
        now = time.monotonic()
        out.append(Sample("upload", status, now - t0, now - start))
        results.append((status, run_id))


async def _phase(base, keys, clients, duration_s, paths_for, upload_key, uploads, honour_retry_after, timeout_s,
                 clients_per_key):
    res = PhaseResult(len(clients), duration_s)
    limits = httpx.Limits(max_connections=len(clients) + 16, max_keepalive_connections=len(clients) + 16)
    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=timeout_s) as http:
        start = time.monotonic()
        deadline = start + duration_s
        tasks = [_reader(http, keys[i // clients_per_key % len(keys)], paths_for(i), start, deadline, res.samples,
                         honour_retry_after) for i in clients]
        if uploads:
            tasks.append(_uploader(http, upload_key, uploads, start, duration_s * 0.9, res.samples, res.uploads))
        await asyncio.gather(*tasks)
    return res


def _run_loop(coro):
    # Its own thread and event loop: the caller may already run one (pytest after Playwright's sync API; a
    # forked reader process inherits that state).
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        return pool.submit(asyncio.run, coro).result()


def _reader_group(conn, *args) -> None:
    conn.send(_run_loop(_phase(*args)).samples)
    conn.close()


def run_phase(base: str, keys: list[str], n_clients: int, duration_s: float, paths_for, *, health: bool = True,
              admin_key: str | None = None, upload_key: str | None = None, uploads: list[bytes] | None = None,
              honour_retry_after: bool = True, timeout_s: float = 60.0,
              clients_per_key: int = CLIENTS_PER_KEY) -> PhaseResult:
    """Run ``n_clients`` readers (``paths_for(i)`` yields client i's paths) for ``duration_s`` against
    ``base``, with the optional health / admin probers and uploads; returns every sample.

    The readers run in groups of :data:`READERS_PER_PROCESS`, one event loop per process (forked), so that
    the load generator's own queueing stays small."""
    before = os.getloadavg()[0]
    probes = []
    if health:
        probes.append(_start_probe(base, "health", "/api/v1/health", {}, 0.1, duration_s))
    if admin_key:
        probes.append(_start_probe(base, "admin", "/api/v1/admin/jobs?limit=5", {"X-API-Key": admin_key}, 1.0,
                                   duration_s))
    groups = [range(i, min(n_clients, i + READERS_PER_PROCESS)) for i in range(0, n_clients, READERS_PER_PROCESS)]
    ctx = multiprocessing.get_context("fork")
    for group in groups[1:]:
        here, there = ctx.Pipe()
        proc = ctx.Process(target=_reader_group, daemon=True, args=(
            there, base, keys, group, duration_s, paths_for, None, [], honour_retry_after, timeout_s, clients_per_key))
        proc.start()
        probes.append((proc, here))
    res = _run_loop(_phase(base, keys, groups[0] if groups else range(0), duration_s, paths_for, upload_key,
                           uploads or [], honour_retry_after, timeout_s, clients_per_key))
    res.clients = n_clients
    for proc, conn in probes:
        res.samples += conn.recv()
        proc.join(timeout=30)
    res.load_average = (before, os.getloadavg()[0])
    return res


# ---------------------------------------------------------------------------------------------- server
class Server:
    """A ``trackscope serve`` subprocess (own process group) on a free port."""

    def __init__(self, data_dir: Path, database_url: str | None, extra_env: dict[str, str] | None = None,
                 args: tuple[str, ...] = ()):
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        env = dict(os.environ, TRACKSCOPE_DATA_DIR=str(data_dir), PYTHONUNBUFFERED="1", **(extra_env or {}))
        env.pop("TRACKSCOPE_QUEUE_URL", None)
        if database_url:
            env["TRACKSCOPE_DATABASE_URL"] = database_url
        else:
            env.pop("TRACKSCOPE_DATABASE_URL", None)
        self.log_path = data_dir / f"server-{self.port}.log"
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen([TRACKSCOPE, "serve", "--port", str(self.port), "--no-demo",
                                      "--log-level", "warning", *args], env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def wait_healthy(self, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited:\n{self.output()[-3000:]}")
            try:
                if httpx.get(self.base + "/api/v1/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        raise RuntimeError("server did not become healthy")

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def rss_kib(self, field_name: str = "VmRSS") -> int:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
        raise RuntimeError(f"no {field_name} for pid {self.proc.pid}")

    def reset_peak(self) -> None:
        Path(f"/proc/{self.proc.pid}/clear_refs").write_text("5")  # VmHWM := VmRSS (Linux >= 4.0)

    def stop(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5)
        self._log.close()


def wait_analysed(base: str, key: str, run_ids: list[int], timeout_s: float) -> Counter:
    """Status counts of the runs once none is queued/running any more (or the time is up)."""
    deadline = time.monotonic() + timeout_s
    statuses: dict[int, str] = {}
    with httpx.Client(base_url=base, headers={"X-API-Key": key}, timeout=30) as c:
        while time.monotonic() < deadline:
            statuses = {i: c.get(f"/api/v1/runs/{i}").json().get("status") for i in run_ids}
            if all(s in ("done", "failed") for s in statuses.values()):
                break
            time.sleep(2)
    return Counter(statuses.values())


# ---------------------------------------------------------------------------------------------- bombs
def gzip_bomb(header: bytes, row: bytes, inflated_bytes: int) -> bytes:
    """A ~1 MB gzip file (one stream) that inflates to ``header`` + ``row`` repeated to ``inflated_bytes``.

    Built without compressing it all: after a full flush a deflate stream forgets what came before, so the
    compressed form of the same 1 MiB block is the same every time and is repeated; the trailer's CRC-32
    is computed over the whole inflated text."""
    block = row * max(1, (1 << 20) // len(row))
    n = max(1, (inflated_bytes - len(header)) // len(block))
    co = zlib.compressobj(9, zlib.DEFLATED, -15)
    head = co.compress(header) + co.flush(zlib.Z_FULL_FLUSH)
    body = co.compress(block) + co.flush(zlib.Z_FULL_FLUSH)
    tail = co.flush(zlib.Z_FINISH)
    crc = zlib.crc32(header)
    for _ in range(n):
        crc = zlib.crc32(block, crc)
    size = len(header) + n * len(block)
    return (b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x02\xff" + head + body * n + tail
            + struct.pack("<II", crc, size & 0xFFFFFFFF))


RUN_HEADER = b"time_s,acc_x_g,acc_y_g,acc_z_g,gyro_x_rps,gyro_y_rps,gyro_z_rps,lat_deg,lon_deg,speed_mps\n"
RUN_ROW = b"0.000,0.00000,0.00000,-1.00000,0.00000,0.00000,0.00000,,,\n"
REFERENCE_HEADER = b"# line: DEMO\nchainage_m,vertical_mm,lateral_mm\n"
REFERENCE_ROW = b"0.00,0.000,0.000\n"


def upload_peak(server: Server, key: str, path: str, name: str, data: bytes, field_name: str = "file"
                ) -> dict[str, float]:
    """One upload's effect on the server process: status, time, peak RSS growth and RSS left, MB."""
    time.sleep(0.5)
    base_kib = server.rss_kib()
    server.reset_peak()
    t0 = time.monotonic()
    r = httpx.post(server.base + path, headers={"X-API-Key": key}, files={field_name: (name, data)}, timeout=900)
    took = time.monotonic() - t0
    peak_kib = server.rss_kib("VmHWM")
    time.sleep(1.0)
    after_kib = server.rss_kib()
    return {"status": r.status_code, "detail": (r.json().get("detail") if r.status_code >= 400 else ""),
            "seconds": took, "peak_growth_mb": (peak_kib - base_kib) / 1024, "left_mb": (after_kib - base_kib) / 1024,
            "upload_mb": len(data) / 1e6}


# ---------------------------------------------------------------------------------------------- commands
def _setup(database_url: str | None, work: Path) -> str:
    """Point this process at the server's data directory and database (a dedicated, empty one: the
    benchmark stores its own data) and migrate it."""
    url = database_url or f"sqlite:///{work / 'trackscope.db'}"
    service_settings(str(work), url, create=True)
    migrate(url)
    return url


def _simulated_log(work: Path, length_m: float = 600.0) -> bytes:
    out = work / "sim.csv.gz"
    subprocess.run([TRACKSCOPE, "simulate", "--out", str(out), "--length-m", str(length_m), "--seed", "11"],
                   check=True, capture_output=True)
    return out.read_bytes()


def load_bench(database_url: str | None = None, duration_s: float = 30.0, clients: int = 200, peak_clients: int = 8,
               peak_s: float = 15.0, n_uploads: int = 20, honour_retry_after: bool = True,
               length_km: float = 20.0) -> dict:
    """The load benchmark (see the module docstring); returns the phases and the upload outcome."""
    work = Path(tempfile.mkdtemp(prefix="ts-bench-load-"))
    url = _setup(database_url, work)
    run_id = store_analysed_run(url, length_km)
    for i in range(60):
        store_run_row(url, f"listed run {i}\n".encode(), f"listed-{i}.csv")
    keys = api_keys(url, max(1, -(-clients // CLIENTS_PER_KEY)), "viewer")
    admin, engineer = api_keys(url, 1, "admin")[0], api_keys(url, 1, "engineer")[0]
    uploads = upload_variants(_simulated_log(work), n_uploads)
    server = Server(work, database_url)
    try:
        server.wait_healthy()
        rng = random.Random(1)

        def paths_for(_i):
            return read_paths(run_id, length_km * 1000, random.Random(rng.random()))

        run_phase(server.base, keys, 2, 3.0, paths_for, health=False)  # warm-up
        peak = run_phase(server.base, keys, peak_clients, peak_s, paths_for, honour_retry_after=honour_retry_after)
        load = run_phase(server.base, keys, clients, duration_s, paths_for, admin_key=admin, upload_key=engineer,
                         uploads=uploads, honour_retry_after=honour_retry_after)
        server_side = httpx.get(server.base + "/api/v1/admin/load", params={"window_s": duration_s},
                                headers={"X-API-Key": admin}, timeout=30).json()
        ids = [i for _, i in load.uploads if i is not None]
        t0 = time.monotonic()
        analysed = wait_analysed(server.base, admin, ids, timeout_s=900)
        return {"peak": peak, "load": load, "uploaded_ids": ids, "analysed": analysed, "server_side": server_side,
                "analysis_wait_s": time.monotonic() - t0, "server_log_500": server.output().count(" 500 "),
                "database": "PostgreSQL" if database_url else "SQLite"}
    finally:
        server.stop()


def _rows_at_cap(n: int) -> bytes:
    """A plain log of ``n`` rows at 100 Hz (no GNSS: the validator refuses it after parsing every row)."""
    t = np.arange(n) / 100.0
    body = "\n".join(f"{x:.2f},0.001,0.002,-1.0003,0.0001,0.0002,0.0003,,," for x in t)
    return RUN_HEADER + body.encode() + b"\n"


def memory_bench(bomb_mib: int = 1000, log_minutes: float = 30.0) -> list[tuple[str, dict]]:
    """Peak server RSS growth of single uploads (see the module docstring)."""
    work = Path(tempfile.mkdtemp(prefix="ts-bench-memory-"))
    url = _setup(None, work)
    with session_scope(url) as db:
        repo.upsert_line(db, {"code": "DEMO", "name": "bench", "stations": [
            {"code": "A", "chainage_m": 0.0}, {"code": "B", "chainage_m": 50_000.0}]})
    key = api_keys(url, 1, "engineer")[0]
    big_log = _simulated_log(work, length_m=72 / 3.6 * 60 * log_minutes)
    cases = [
        ("run log: gzip bomb", "/api/v1/runs", "bomb.csv.gz", gzip_bomb(RUN_HEADER, RUN_ROW, bomb_mib << 20)),
        ("reference: gzip bomb", "/api/v1/lines/DEMO/references", "bomb-ref.csv.gz",
         gzip_bomb(REFERENCE_HEADER, REFERENCE_ROW, bomb_mib << 20)),
        ("run log: gzip bomb of 213-byte rows (the inflated-size cap first)", "/api/v1/runs", "wide.csv.gz",
         gzip_bomb(RUN_HEADER, RUN_ROW.replace(b"0.00000,", b"0." + b"0" * 36 + b",", 7), bomb_mib << 20)),
        ("run log: 200 MB plain rows", "/api/v1/runs", "plain.csv", RUN_HEADER + RUN_ROW * (200_000_000 // len(RUN_ROW))),
        ("run log: 1.49 M rows (just under the row cap), parsed in full", "/api/v1/runs", "at-cap.csv",
         _rows_at_cap(1_490_000)),
        (f"run log: valid {log_minutes:g} min 100 Hz ({len(big_log) / 1e6:.1f} MB gz)", "/api/v1/runs", "big.csv.gz",
         big_log),
    ]
    server = Server(work, None)
    out = []
    try:
        server.wait_healthy()
        for label, path, name, data in cases:
            out.append((label, upload_peak(server, key, path, name, data)))
    finally:
        server.stop()
    return out


def _fmt_ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f} ms"


def print_load(r: dict) -> bool:
    """Print the load benchmark's figures against the targets; True when all are met."""
    peak, load = r["peak"], r["load"]
    la = f"load average {load.load_average[0]:.1f} -> {load.load_average[1]:.1f} (2 cores, shared)"
    st = load.statuses()
    n500 = sum(1 for s in load.samples if s.status >= 500 and s.status != 503)
    good = load.good_per_s()
    ratio = good / peak.good_per_s() if peak.good_per_s() else 0.0
    p99 = load.latency_ms("health", 0.99, wire=True)
    analysed = r["analysed"]
    print(f"Load benchmark ({r['database']}), readers: runs list (limit=50) and 1 km profile.csv slices; {la}")
    print(f"  peak: {peak.clients} clients, {peak.duration_s:.0f} s: good {peak.good_per_s():.1f} req/s "
          f"(statuses {dict(peak.statuses())}), read p50 {_fmt_ms(peak.latency_ms('read', 0.5))}, "
          f"load average {peak.load_average[0]:.1f} -> {peak.load_average[1]:.1f}")
    print(f"  load: {load.clients} clients, {load.duration_s:.0f} s: good {good:.1f} req/s = {ratio:.0%} of the peak "
          f"(target >= 80 %: {'met' if ratio >= 0.8 else 'NOT met'})")
    print(f"    statuses {dict(sorted(st.items()))}; 503 share {st.get(503, 0) / max(1, sum(st.values())):.0%}, "
          f"503 answered in p95 {_fmt_ms(load.latency_ms('read', 0.95, 503))}; "
          f"200 in p50 {_fmt_ms(load.latency_ms('read', 0.5, 200))}, p95 {_fmt_ms(load.latency_ms('read', 0.95, 200))}")
    api = r["server_side"]["lanes"]["api"]
    print(f"    server side (arrival to answer, api lane): served p50 {api['served_p50_ms']} ms, p99 "
          f"{api['served_p99_ms']} ms; shed p50 {api['shed_p50_ms']} ms, p99 {api['shed_p99_ms']} ms "
          f"(the rest of the client-side times is the load generator's own queueing on the shared cores)")
    print(f"    client transport errors / time-outs (status 0): {st.get(0, 0)}")
    print(f"    responses 500 (or other 5xx but 503), all kinds: {n500} (target 0: {'met' if n500 == 0 else 'NOT met'})")
    health = r["server_side"]["lanes"]["health"]
    print(f"    health p50 {_fmt_ms(load.latency_ms('health', 0.5, wire=True))}, p99 {_fmt_ms(p99)} "
          f"(target < 200 ms: {'met' if p99 is not None and p99 < 200 else 'NOT met'}); statuses "
          f"{dict(load.statuses('health'))}; until the answer arrived at the prober's socket (what a checker "
          f"on a host of its own sees)")
    print(f"      the same read by the prober process (with its own scheduling delay on the shared cores): "
          f"p50 {_fmt_ms(load.latency_ms('health', 0.5))}, p99 {_fmt_ms(load.latency_ms('health', 0.99))}; "
          f"server side (app only, arrival to answer): p50 {health['served_p50_ms']} ms, p99 "
          f"{health['served_p99_ms']} ms")
    print(f"    admin (jobs list) p50 {_fmt_ms(load.latency_ms('admin', 0.5))}, max {_fmt_ms(load.latency_ms('admin', 1.0))}"
          f", statuses {dict(load.statuses('admin'))}")
    stored = len(r["uploaded_ids"])
    print(f"  uploads during the load: {len(load.uploads)} made, statuses {dict(Counter(s for s, _ in load.uploads))}, "
          f"{stored} stored, analysed {dict(analysed)} after {r['analysis_wait_s']:.0f} s more "
          f"(target all {len(load.uploads)} stored and analysed: "
          f"{'met' if stored == len(load.uploads) and analysed.get('done', 0) == stored else 'NOT met'})")
    return (ratio >= 0.8 and n500 == 0 and p99 is not None and p99 < 200 and stored == len(load.uploads)
            and analysed.get("done", 0) == stored)


def print_memory(rows: list[tuple[str, dict]]) -> bool:
    la = os.getloadavg()
    print(f"Memory benchmark: peak RSS growth of the server process per upload (VmHWM reset before each); "
          f"load average {la[0]:.1f}")
    ok = True
    for label, r in rows:
        met = r["peak_growth_mb"] < 300
        ok &= met
        print(f"  {label}: {r['upload_mb']:.1f} MB sent -> {r['status']} in {r['seconds']:.1f} s; peak +{r['peak_growth_mb']:.0f} MB "
              f"(target < 300 MB: {'met' if met else 'NOT met'}), left +{r['left_mb']:.0f} MB"
              + (f"; {r['detail']}" if r["detail"] else ""))
    return ok
