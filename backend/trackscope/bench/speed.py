"""Speed and memory benchmark (``trackscope bench speed``).

1. Simulate a long 100 Hz run with :func:`trackscope.simulate.run.simulate_run` (log v1 + truth).
2. On a slice (default the first 2 minutes) run the estimator with the filterpy reference and with
   the fast path on the same data and model: their filter+smoother times (ratio) and the largest
   profile difference.
3. The fast path alone on the whole run, both channels: wall time and peak traced memory.
4. The whole pipeline (:func:`trackscope.pipeline.analyze_run`) on the log in a child process: wall
   time and peak resident memory.
5. The command line as a user runs it, ``trackscope analyze LOG --out CSV``, each in a fresh process:
   *cold* (an empty numba cache: the compiled loops are built) and *warm* (the cache of the cold
   run), wall and CPU time, and the start-up alone (importing the command's modules).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from trackscope.estimation.estimator import EstimatorOptions, estimate_channel
from trackscope.estimation.params import load_vehicle
from trackscope.simulate.run import simulate_run


def _channel_inputs(resp, channel):
    r = resp[channel]
    d = np.asarray(r["distance_m"], dtype=float)
    return (np.asarray(r["t_s"], dtype=float), np.asarray(r["sensor_acc_mps2"], dtype=float),
            np.asarray(r["rate_car_body_rps"], dtype=float), np.asarray(r["speed_mps"], dtype=float),
            d - d[0])


def _slice(arrays, n):
    return tuple(a[:n] for a in arrays)


def _estimate(channel, arrays, vehicle, sensor_x_m, method):
    t, acc, rate, v, d = arrays
    opts = EstimatorOptions(method=method)
    t0 = time.perf_counter()
    est = estimate_channel(channel, t, acc, rate, v, d, vehicle, sensor_x_m=sensor_x_m, options=opts)
    return est, time.perf_counter() - t0


#: Shared head of the child-process scripts: imports and the peak-memory reading.
_CHILD_PRELUDE = r"""
import json, resource, sys, time
def peak_rss_mb():
    # VmHWM is per address space (reset by exec); ru_maxrss survives exec on Linux and would
    # report the parent's peak
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
"""

_ESTIMATOR_CHILD = _CHILD_PRELUDE + r"""
import numpy as np
from trackscope.estimation.estimator import EstimatorOptions, estimate_channel
from trackscope.estimation.params import load_vehicle
baseline = peak_rss_mb()
data = np.load(sys.argv[1])
x_m = float(sys.argv[2])
vehicle = load_vehicle(sys.argv[3])
# warm-up (numba cache load) on a short slice
estimate_channel("vertical", *[data[f"vertical_{i}"][:3000] for i in range(5)], vehicle, sensor_x_m=x_m)
t0 = time.perf_counter()
for ch in ("vertical", "lateral"):
    est = estimate_channel(ch, *[data[f"{ch}_{i}"] for i in range(5)], vehicle, sensor_x_m=x_m,
                           options=EstimatorOptions())
    del est
wall = time.perf_counter() - t0
print(json.dumps({"wall_s": wall, "baseline_rss_mb": baseline, "maxrss_mb": peak_rss_mb()}))
"""

_PIPELINE_CHILD = _CHILD_PRELUDE + r"""
t0 = time.perf_counter()
from trackscope.ingest.metadata import read_sidecar
from trackscope.pipeline import analyze_run
t_import = time.perf_counter() - t0
baseline = peak_rss_mb()
path = sys.argv[1]
meta = read_sidecar(path)
t0 = time.perf_counter()
res = analyze_run(path, meta)
wall = time.perf_counter() - t0
first = {"wall_s": wall, "import_s": t_import, "maxrss_mb": peak_rss_mb(), "baseline_rss_mb": baseline,
         "timings_s": res.timings_s}
del res
# the same again in this process: what a long-lived worker spends per run (libraries loaded, numba
# kernels loaded), and the CSV the command line writes
t0 = time.perf_counter()
res = analyze_run(path, meta)
first["warm_wall_s"] = time.perf_counter() - t0
first["warm_timings_s"] = res.timings_s
t0 = time.perf_counter()
res.profile_csv()
first["csv_s"] = time.perf_counter() - t0
print(json.dumps(first))
"""

#: The libraries an analysis cannot do without, and the first call of the compiled kernels (cached).
_LIBRARIES = ("import numpy, pandas, scipy.signal, scipy.linalg; from trackscope.estimation import kalman; "
              "import numpy as np; kalman._forward_lti(np.eye(2), np.ones((2, 1)), np.ones((3, 1)), np.zeros(2), "
              "np.zeros((3, 2)), 1); kalman._backward_lti(np.eye(2), np.eye(2), np.ones((3, 2)), np.zeros(2), "
              "np.zeros((3, 2)), 2, 0)")

#: The command line entry point, run as ``python -c`` so that the benchmark's interpreter is used.
_CLI = "import sys; from trackscope.cli import main; sys.exit(main())"


def _timed_child(argv: list[str], env: dict[str, str]) -> dict:
    """Wall and CPU (user + system) time of one child process, s."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=1800)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[2:4])} failed: {(proc.stderr or proc.stdout).strip()[-500:]}")
    return {"wall_s": wall, "cpu_s": cpu}


def cli_start_times(log: Path, workdir: Path, repeats: int = 2) -> dict:
    """``trackscope analyze`` of ``log`` in fresh processes: cold (empty numba cache) and warm.

    Parameters
    ----------
    log : Path
        A run log with its sidecar.
    workdir : Path
        Holds the numba cache of these runs and their output.
    repeats : int
        Warm runs (the best is reported; the machine is shared).

    Returns
    -------
    dict
        ``cold`` and ``warm`` (``wall_s``, ``cpu_s``), ``imports`` (start-up only: importing the
        analyze command, warm), ``libraries`` (importing numpy, pandas, scipy.signal and loading the
        two cached kernels: the floor of any analysis in a fresh process), ``load_average`` (1-min,
        before and after).
    """
    cache = Path(tempfile.mkdtemp(prefix="numba_cache_", dir=workdir))
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    argv = [sys.executable, "-c", _CLI, "analyze", str(log), "--out", str(workdir / "bench_cli_profile.csv")]
    load0 = os.getloadavg()[0]
    cold = _timed_child(argv, env)
    warm = min((_timed_child(argv, env) for _ in range(repeats)), key=lambda r: r["wall_s"])
    imports = min((_timed_child([sys.executable, "-c", "import trackscope.commands.analyze"], env)
                   for _ in range(repeats)), key=lambda r: r["wall_s"])
    # the floor that no change of ours can lower: the interpreter and the libraries every analysis
    # uses (scipy.signal is loaded at first use by the project, but every analysis uses it)
    libraries = min((_timed_child([sys.executable, "-c", _LIBRARIES], env) for _ in range(repeats)),
                    key=lambda r: r["wall_s"])
    return {"cold": cold, "warm": warm, "imports": imports, "libraries": libraries,
            "numba_cache_files": sorted(p.name for p in cache.rglob("*.nbi")),
            "load_average": [load0, os.getloadavg()[0]]}


def run_speed_bench(duration_min: float = 60.0, slice_min: float = 2.0, speed_kmh: float = 90.0,
                    seed: int = 1, workdir: str | None = None, pipeline: bool = True, cli: bool = True,
                    progress=None) -> dict:
    """Run the benchmark; returns a JSON-able dict of the measured figures.

    Parameters
    ----------
    duration_min : float
        Length of the simulated log, minutes.
    slice_min : float
        Length of the slice on which the filterpy reference and the fast path are compared.
    speed_kmh : float
        Constant running speed of the simulated run.
    seed : int
    workdir : str, optional
        Where the log is written (default: a temporary directory, removed afterwards).
    pipeline : bool
        Also time ``trackscope.pipeline.analyze_run`` in a child process.
    cli : bool
        Also time ``trackscope analyze`` cold and warm (:func:`cli_start_times`).
    progress : callable(str), optional
        Receives one line per finished step.
    """
    say = progress or (lambda s: None)
    out: dict = {"duration_min": duration_min, "slice_min": slice_min, "speed_kmh": speed_kmh,
                 "fs_hz": 100.0}
    tmp = tempfile.TemporaryDirectory() if workdir is None else None
    base = Path(tmp.name if tmp else workdir)
    base.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        sim = simulate_run(base / "bench_speed.csv", length_m=speed_kmh / 3.6 * duration_min * 60.0,
                           speed_kmh=speed_kmh, seed=seed, gzip=False)
        out["simulate_s"] = time.perf_counter() - t0
        say(f"simulated {duration_min:g} min log in {out['simulate_s']:.1f} s")
        resp = sim["responses"]
        vehicle = load_vehicle(sim["summary"]["vehicle"])
        sensor_x_m = vehicle.half_car_body_base_m
        chans = {ch: _channel_inputs(resp, ch) for ch in ("vertical", "lateral")}
        n_total = chans["vertical"][0].size
        out["n_samples"] = int(n_total)

        # warm-up: numba compilation (or loading its cache) happens once per process
        t0 = time.perf_counter()
        _estimate("vertical", _slice(chans["vertical"], 2000), vehicle, sensor_x_m, "fast")
        out["warmup_s"] = time.perf_counter() - t0

        # --- reference vs fast on the same slice ------------------------------------------
        n_slice = min(n_total, int(slice_min * 60 * 100))
        ref_rows = []
        for ch in ("vertical", "lateral"):
            arr = _slice(chans[ch], n_slice)
            # best of 2 (reference) / 5 (fast) runs: the machine is shared, the minimum is the work
            refs = [_estimate(ch, arr, vehicle, sensor_x_m, "reference") for _ in range(2)]
            fasts = [_estimate(ch, arr, vehicle, sensor_x_m, "fast") for _ in range(5)]
            est_ref, est_fast = refs[0][0], fasts[0][0]
            wall_ref = min(w for _, w in refs)
            wall_fast = min(w for _, w in fasts)
            k_ref = min(e.diagnostics["timings_s"]["kalman"] for e, _ in refs)
            k_fast = min(e.diagnostics["timings_s"]["kalman"] for e, _ in fasts)
            diff = np.nanmax(np.abs(est_fast.profile_mm - est_ref.profile_mm))
            row = {"channel": ch, "n_samples": int(n_slice), "reference_kalman_s": k_ref,
                   "fast_kalman_s": k_fast, "kalman_ratio": k_ref / k_fast,
                   "reference_estimate_s": wall_ref, "fast_estimate_s": wall_fast,
                   "estimate_ratio": wall_ref / wall_fast, "max_profile_diff_mm": float(diff),
                   "reference_kalman_s_scaled_to_run": k_ref * n_total / n_slice}
            ref_rows.append(row)
            say(f"{ch}: reference {k_ref:.2f} s, fast {k_fast:.4f} s (x{k_ref / k_fast:.0f}) on "
                f"{slice_min:g} min; max profile difference {diff:.2e} mm")
        out["reference_vs_fast"] = ref_rows

        # --- fast path on the whole run: time (no tracing), then memory ------------------------
        input_bytes = sum(a.nbytes for ch in chans.values() for a in ch)
        walls = {}
        out_bytes = 0
        t0 = time.perf_counter()
        for ch in ("vertical", "lateral"):
            est, wall = _estimate(ch, chans[ch], vehicle, sensor_x_m, "fast")
            walls[ch] = {"wall_s": wall, **{k: float(v) for k, v in est.diagnostics["timings_s"].items()}}
            out_bytes += est.profile_mm.nbytes + est.distance_m.nbytes + est.speed_mps.nbytes
            del est
        total = time.perf_counter() - t0
        tracemalloc.start()
        for ch in ("vertical", "lateral"):
            est, _ = _estimate(ch, chans[ch], vehicle, sensor_x_m, "fast")
            del est
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        # the same in a fresh child process: its peak resident set (interpreter + libraries included)
        npz = base / "bench_speed_inputs.npz"
        np.savez(npz, **{f"{ch}_{i}": a for ch, arrs in chans.items() for i, a in enumerate(arrs)})
        proc = subprocess.run([sys.executable, "-c", _ESTIMATOR_CHILD, str(npz), str(sensor_x_m),
                               sim["summary"]["vehicle"]], capture_output=True, text=True, timeout=900)
        try:
            child = json.loads(proc.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            child = {"error": (proc.stderr or "no output").strip().splitlines()[-1:]}
        out["fast_full_run"] = {"channels": walls, "wall_s": total, "peak_traced_mb": peak / 2**20,
                                "input_arrays_mb": input_bytes / 2**20, "output_arrays_mb": out_bytes / 2**20,
                                "child_process": child}
        say(f"fast path, whole run, both channels: {total:.2f} s, peak traced memory {peak / 2**20:.0f} MB; "
            f"child process: {child.get('wall_s', float('nan')):.2f} s, peak RSS {child.get('maxrss_mb', float('nan')):.0f} MB "
            f"(baseline after imports {child.get('baseline_rss_mb', float('nan')):.0f} MB)")

        if pipeline:
            proc = subprocess.run([sys.executable, "-c", _PIPELINE_CHILD, str(sim["log"])],
                                  capture_output=True, text=True, timeout=1800)
            if proc.returncode != 0:
                raise RuntimeError(f"analyze_run failed: {proc.stderr.strip()[-500:]}")
            res = json.loads(proc.stdout.strip().splitlines()[-1])
            out["pipeline"] = res
            say(f"pipeline analyze_run: {res['wall_s']:.2f} s wall, peak RSS {res['maxrss_mb']:.0f} MB")
        if cli:
            out["cli"] = cli_start_times(Path(sim["log"]), base)
            c = out["cli"]
            say(f"trackscope analyze: cold {c['cold']['wall_s']:.2f} s, warm {c['warm']['wall_s']:.2f} s wall "
                f"(start-up {c['imports']['wall_s']:.2f} s)")
    finally:
        if tmp is not None:
            tmp.cleanup()
    return out
