"""``trackscope bench seed|speed|robustness``: the chapter-3 seed study, the speed benchmark and the
accuracy-robustness matrix."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys

from trackscope.estimation.estimator import EstimatorOptions


def add_parser(subparsers) -> None:
    """Register ``bench`` with its two subcommands."""
    p = subparsers.add_parser("bench", help="benchmarks: chapter-3 seed study, speed/memory",
                              description="Benchmarks (commands, not tests).")
    sub = p.add_subparsers(dest="bench_command", metavar="BENCH")

    s = sub.add_parser("seed", help="rerun the dissertation's chapter-3 numerical study (Tables 3.5, 3.7, 3.10, 3.12)")
    s.add_argument("--seeds", type=int, default=3, help="number of random profiles/noise draws (default 3)")
    s.add_argument("--first-seed", type=int, default=1)
    s.add_argument("--rows", default="all",
                   help="comma list of measurement sets: T,S (4DOF), M1..M6, A1..A6 (6DOF), or 'all'")
    s.add_argument("--formulations", default="conventional,a,b")
    s.add_argument("--length-m", type=float, default=1000.0)
    s.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                   help="override an EstimatorOptions field for every row, e.g. --option regulariser=10 "
                        "--option combine_axles=false (repeatable)")
    s.add_argument("--noise-from-data", action="store_true",
                   help="estimate R from each signal's high-frequency floor instead of the known 5 %% noise")
    s.add_argument("--json", dest="json_path", help="also write all rows (every seed) to this JSON file")
    s.set_defaults(func=_seed)

    q = sub.add_parser("speed", help="fast path vs filterpy reference, whole-run time and memory")
    q.add_argument("--minutes", type=float, default=60.0, help="simulated log length (default 60)")
    q.add_argument("--slice-minutes", type=float, default=2.0,
                   help="slice on which the filterpy reference is timed against the fast path (default 2)")
    q.add_argument("--no-pipeline", action="store_true", help="skip timing trackscope.pipeline.analyze_run")
    q.add_argument("--no-cli", action="store_true", help="skip timing 'trackscope analyze' cold and warm")
    q.add_argument("--seed", type=int, default=1)
    q.add_argument("--json", dest="json_path")
    q.set_defaults(func=_speed)
    rep = sub.add_parser("report", help="exception-report generation time and PDF size (issue 12 targets)")
    rep.add_argument("--km", type=float, default=20.0, help="line length, km (default 20)")
    rep.add_argument("--exceptions", type=int, default=50, help="isolated defects built in (default 50)")
    rep.add_argument("--measure-set", choices=("jp-versine", "en13848", "fra"), default="jp-versine")
    rep.add_argument("--repeats", type=int, default=3)
    rep.set_defaults(func=_report)
    al = sub.add_parser("alert", help="time from analysis finished to the alert at a local webhook receiver")
    al.add_argument("--km", type=float, default=None,
                    help="condition length, km (default 20; with --service: the simulated run, default 3)")
    al.add_argument("--exceptions", type=int, default=50)
    al.add_argument("--service", action="store_true",
                    help="through the service: a simulated run with urgent dips stored and analysed by the worker "
                         "(SQLite in a temporary directory), alerts from its report hook")
    al.add_argument("--dips", type=int, default=3, help="with --service: urgent dips in the run (default 3)")
    al.set_defaults(func=_alert)
    ld = sub.add_parser("load", help="web service under load: throughput, shedding, health latency, uploads (issue 11)")
    ld.add_argument("--database-url", help="a dedicated, empty database (default: SQLite in a temporary folder)")
    ld.add_argument("--clients", type=int, default=200)
    ld.add_argument("--seconds", type=float, default=30.0)
    ld.add_argument("--peak-clients", type=int, default=8)
    ld.add_argument("--uploads", type=int, default=20)
    ld.add_argument("--ignore-retry-after", action="store_true", help="readers retry at once after 429/503")
    ld.set_defaults(func=_load)
    mem = sub.add_parser("memory", help="peak server RSS growth of single uploads incl. gzip bombs (issue 11)")
    mem.add_argument("--bomb-mib", type=int, default=1000, help="inflated size of the bombs, MiB (default 1000)")
    mem.add_argument("--log-minutes", type=float, default=30.0, help="length of the valid log, min (default 30)")
    mem.set_defaults(func=_memory)
    fz = sub.add_parser("fuzz", help="schemathesis against the OpenAPI of a real server: server errors (issue 11)")
    fz.add_argument("--max-examples", type=int, default=20, help="test cases per operation and phase (default 20)")
    fz.add_argument("--seed", type=int, default=1)
    fz.add_argument("--phases", default="examples,coverage,fuzzing")
    fz.add_argument("--max-time", type=float, default=None, help="time budget, s")
    fz.set_defaults(func=_fuzz)
    r = sub.add_parser("robustness", add_help=False,
                       help="accuracy over speeds, sample rates, noise, parameter errors, mountings, curves "
                            "(options: trackscope bench robustness --help)")
    r.set_defaults(func=_robustness, forward_args=True)
    fu = sub.add_parser("fusion", add_help=False,
                        help="multi-run fusion: accuracy, bad run, coverage, change detection, scale (issue 9; "
                             "options: trackscope bench fusion --help)")
    fu.set_defaults(func=_fusion, forward_args=True)
    c = sub.add_parser("calibration", add_help=False,
                       help="vehicle calibration: cars far from their preset, parameter recovery, cost "
                            "(options: trackscope bench calibration --help)")
    c.set_defaults(func=_calibration, forward_args=True)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _load(args) -> int:
    from trackscope.api.bench_load import load_bench, print_load

    r = load_bench(args.database_url, args.seconds, args.clients, args.peak_clients, n_uploads=args.uploads,
                   honour_retry_after=not args.ignore_retry_after)
    return 0 if print_load(r) else 1


def _memory(args) -> int:
    from trackscope.api.bench_load import memory_bench, print_memory

    return 0 if print_memory(memory_bench(args.bomb_mib, args.log_minutes)) else 1


def _fuzz(args) -> int:
    from trackscope.api.bench_fuzz import fuzz, print_fuzz

    return 0 if print_fuzz(fuzz(args.max_examples, args.seed, args.phases, args.max_time)) else 1


def _report(args) -> int:
    from trackscope.bench.report import run_report_bench  # only the benchmark that runs is imported

    r = run_report_bench(args.km, args.exceptions, repeats=args.repeats, measure_set=args.measure_set)
    print(f"Report benchmark: {r['length_km']:g} km line, {r['n_exceptions']} exceptions found "
          f"({r['n_exceptions_requested']} defects built in), measure set {args.measure_set}, "
          f"{r['channels']} plotted channels, {r['km_per_page']:g} km per plot page; best of {args.repeats}.")
    print(f"  build {r['build_s']:.3f} s + PDF {r['pdf_s']:.3f} s + CSV {r['csv_s']:.3f} s = {r['total_s']:.2f} s "
          f"(target < 5 s: {'met' if r['total_s'] < 5 else 'NOT met'})")
    print(f"  PDF {r['pdf_bytes'] / 1e6:.2f} MB, {r['pages']} pages (target < 5 MB: "
          f"{'met' if r['pdf_bytes'] < 5e6 else 'NOT met'})")
    return 0


def _alert(args) -> int:
    if args.service:
        return _service_alert(args)
    from trackscope.bench.report import run_alert_bench  # only the benchmark that runs is imported

    args.km = 20.0 if args.km is None else args.km
    r = run_alert_bench(args.km, args.exceptions)
    print(f"Alert benchmark: {args.km:g} km condition, report data + PDF {r['report_s']:.2f} s, "
          f"{r['n_sent']}/{r['n_events']} alerts sent to a local webhook receiver.")
    if r["first_s"] is None:
        print("  nothing received")
        return 1
    print(f"  first alert received {r['first_s']:.2f} s, last {r['last_s']:.2f} s after the analysis finished "
          f"(target < 10 s: {'met' if r['last_s'] < 10 else 'NOT met'})")
    return 0


def _service_alert(args) -> int:
    from trackscope.worker.alert_bench import run_service_alert_bench  # only the benchmark that runs is imported

    r = run_service_alert_bench(3.0 if args.km is None else args.km, args.dips)
    rep = r["report"] or {}
    t = rep.get("timings_s", {})
    print(f"Service alert benchmark: {r['length_km']:g} km simulated run with {r['n_dips']} urgent dips, analysed by "
          f"the worker ({r['outcome']}) in {r['analysis_s']:.1f} s ({r['n_points']} points).")
    print(f"  report hook: build {t.get('build', float('nan')):.2f} s + PDF {t.get('pdf', float('nan')):.2f} s; "
          f"{rep.get('n_exceptions')} exceptions ({rep.get('n_urgent')} urgent), {rep.get('n_pages')} pages, "
          f"{(rep.get('pdf_bytes') or 0) / 1e6:.2f} MB; hook done {r['hook_s']:.2f} s after the results were committed")
    if r["first_s"] is None:
        print("  nothing received at the webhook")
        return 1
    print(f"  {r['n_received']} webhook bodies ({', '.join(r['kinds'])}): first {r['first_s']:.2f} s, last "
          f"{r['last_s']:.2f} s after the analysis finished (target < 10 s: {'met' if r['last_s'] < 10 else 'NOT met'})")
    return 0
def _calibration(args) -> int:
    from trackscope.bench import calibration

    return calibration.main(list(args.extra_args))


def _robustness(args) -> int:
    from trackscope.bench import robustness  # only the benchmark that runs is imported

    return robustness.main(list(args.extra_args))


def _fusion(args) -> int:
    from trackscope.bench import fusion  # local, like the other benchmarks: only this one needs it

    return fusion.main(list(args.extra_args))


def _fmt(x, spec):
    return "   -  " if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def _parse_options(items):
    types = {f.name: f.type for f in dataclasses.fields(EstimatorOptions)}
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in types:
            raise SystemExit(f"--option {item!r}: expected NAME=VALUE with NAME one of {', '.join(types)}")
        v = value.strip()
        if v.lower() in ("none", "null"):
            out[name] = None
        elif v.lower() in ("true", "false"):
            out[name] = v.lower() == "true"
        else:
            try:
                out[name] = int(v) if v.lstrip("-").isdigit() else float(v)
            except ValueError:
                out[name] = v
    return out


def _seed(args) -> int:
    from trackscope.bench import seed as sb  # only the benchmark that runs is imported

    option_changes = _parse_options(args.option)
    rows = sb.ROWS
    if args.rows != "all":
        wanted = [r.strip() for r in args.rows.split(",") if r.strip()]
        rows = [r for r in sb.ROWS if r[2] in wanted]
        if not rows:
            print(f"no such rows: {args.rows}", file=sys.stderr)
            return 2
    forms = [f.strip() for f in args.formulations.split(",") if f.strip()]
    all_rows = []
    for k in range(args.seeds):
        setup = sb.StudySetup(seed=args.first_seed + k, length_m=args.length_m,
                              score_to_m=args.length_m - 50.0, known_noise=not args.noise_from_data)
        print(f"seed {setup.seed}: ", end="", flush=True)
        res = sb.run_study(setup, rows=rows, formulations=forms,
                           progress=lambda r: print(".", end="", flush=True), **option_changes)
        print()
        for r in res:
            r["seed"] = setup.seed
        all_rows.extend(res)

    print()
    print("Chapter-3 seed study: FRA class 4 (Table 3.2), 90 km/h, 100 Hz, 5 % noise (eq. 3.33), "
          f"{args.length_m:g} m, band 6-60 m, scored {50:g}-{args.length_m - 50:g} m, {args.seeds} seed(s).")
    print("Responses from the 6DOF model; estimate placed at the track point under the sensor (car body above the")
    print("front bogie); truth = point profile there (what the leading wheel runs over), same band-pass; uncorrected")
    print("(no Hilbert phase borrowing). 'avg' = against the bogie-average profile (r(x+l_t)+r(x-l_t))/2 instead.")
    print("Values: mean over seeds [min..max of RMSD]." +
          (f" Option changes: {option_changes}" if option_changes else ""))
    print()
    hdr = (f"{'dir':8} {'model':5} {'set':3} {'form':12} | {'RMSD %':>22} {'CC':>6} {'RMSE mm':>8} | "
           f"{'avg RMSD':>8} {'avg CC':>6} | {'diss RMSD':>9} {'diss CC':>7} {'diss RMSE':>9} | target")
    print(hdr)
    print("-" * len(hdr))
    failed_targets = []
    for direction, model, set_name in rows:
        for f in forms:
            sel = [r for r in all_rows if (r["direction"], r["model"], r["set"], r["formulation"]) ==
                   (direction, model, set_name, f)]
            errs = [r["error"] for r in sel if r["error"]]
            vals = lambda key: [r[key] for r in sel if not r["error"]]  # noqa: E731
            rm, cc, rmse = vals("rmsd_pct"), vals("cc"), vals("rmse_mm")
            ra, ca = vals("rmsd_pct_bogie_avg"), vals("cc_bogie_avg")
            mean = lambda v: float(sum(v) / len(v)) if v else math.nan  # noqa: E731
            diss = sb.DISSERTATION.get((direction, model, set_name), {}).get(f) or (None, None, None)
            tgt = sb.TARGETS.get((direction, model, set_name)) if f == "a" else None
            verdict = ""
            if tgt:
                ok = mean(rm) <= tgt[0] and mean(cc) >= tgt[1]
                verdict = f"RMSD<={tgt[0]:g} CC>={tgt[1]:g}: {'met' if ok else 'NOT met'}"
                if not ok:
                    failed_targets.append((direction, model, set_name))
            rng = f"[{min(rm):.1f}..{max(rm):.1f}]" if rm else ""
            print(f"{direction:8} {model:5} {set_name:3} {f:12} | {_fmt(mean(rm), '8.1f')} {rng:>13} "
                  f"{_fmt(mean(cc), '6.3f')} {_fmt(mean(rmse), '8.2f')} | {_fmt(mean(ra), '8.1f')} "
                  f"{_fmt(mean(ca), '6.3f')} | {_fmt(diss[0], '9.1f')} {_fmt(diss[1], '7.2f')} "
                  f"{_fmt(diss[2], '9.2f')} | {verdict}")
            for e in sorted(set(errs)):
                print(f"    error: {e}")
    if args.json_path:
        with open(args.json_path, "w", encoding="utf-8") as fh:
            json.dump(all_rows, fh, indent=1, default=str)
    if failed_targets:
        print("\ntargets not met: " + ", ".join("/".join(t) for t in failed_targets))
    return 0


def _speed(args) -> int:
    from trackscope.bench.speed import run_speed_bench  # only the benchmark that runs is imported

    res = run_speed_bench(duration_min=args.minutes, slice_min=args.slice_minutes,
                          pipeline=not args.no_pipeline, cli=not args.no_cli, seed=args.seed, progress=print)
    print()
    print(f"Speed benchmark: {args.minutes:g} min at 100 Hz ({res['n_samples']} samples), one process; "
          f"numba warm-up {res['warmup_s']:.2f} s (not counted). Slice timings: best of 2 (filterpy) / 5 (fast).")
    for r in res["reference_vs_fast"]:
        print(f"  {r['channel']:8}: filter+smoother on {args.slice_minutes:g} min: filterpy {r['reference_kalman_s']:.3f} s, "
              f"fast {r['fast_kalman_s']:.4f} s -> x{r['kalman_ratio']:.0f}; whole estimate_channel "
              f"x{r['estimate_ratio']:.1f}; max |profile difference| {r['max_profile_diff_mm']:.2e} mm "
              f"(filterpy scaled to the run: {r['reference_kalman_s_scaled_to_run']:.0f} s)")
    f = res["fast_full_run"]
    print(f"  fast path, whole run, both channels: {f['wall_s']:.2f} s; peak traced memory {f['peak_traced_mb']:.0f} MB "
          f"(inputs {f['input_arrays_mb']:.0f} MB, outputs {f['output_arrays_mb']:.0f} MB)")
    c = f.get("child_process") or {}
    if "wall_s" in c:
        print(f"  same in a fresh process: {c['wall_s']:.2f} s, peak RSS {c['maxrss_mb']:.0f} MB "
              f"(of which {c['baseline_rss_mb']:.0f} MB interpreter + libraries after imports)")
    p = res.get("pipeline")
    if p:
        print(f"  pipeline analyze_run (child process): {p['wall_s']:.2f} s wall, peak RSS {p['maxrss_mb']:.0f} MB "
              f"({p['baseline_rss_mb']:.0f} MB after imports), "
              f"stages {json.dumps({k: round(v, 2) for k, v in p['timings_s'].items()})}")
        if "warm_wall_s" in p:
            print(f"  same again in that process (libraries and kernels loaded, as in a worker): "
                  f"{p['warm_wall_s']:.2f} s wall, stages "
                  f"{json.dumps({k: round(v, 2) for k, v in p['warm_timings_s'].items()})}; "
                  f"writing the profile CSV {p['csv_s']:.2f} s")
    c = res.get("cli")
    if c:
        print(f"  trackscope analyze ({args.minutes:g}-min log, fresh process each; load average "
              f"{c['load_average'][0]:.1f} -> {c['load_average'][1]:.1f} on {os.cpu_count()} cores):")
        for key, label in (("cold", "cold (empty numba cache)"), ("warm", "warm (best of 2)"),
                           ("imports", "start-up only (imports, warm)"),
                           ("libraries", "numpy+pandas+scipy.signal+kernels")):
            print(f"    {label:34}: {c[key]['wall_s']:.2f} s wall, {c[key]['cpu_s']:.2f} s CPU")
        print("    targets (issue 10): warm < 2 s, cold < 4 s wall on this machine; the last line is the floor of a "
              "fresh process, which no change of the project's own code lowers")
    if args.json_path:
        with open(args.json_path, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=1, default=str)
    return 0
