"""``trackscope simulate``: write a synthetic run log v1 + sidecar metadata + truth CSV."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from trackscope.estimation.params import ParameterError
from trackscope.simulate.run import simulate_run


def _pair(text: str) -> tuple[float, float]:
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if len(parts) != 2:
        raise argparse.ArgumentTypeError("expected two comma-separated numbers, e.g. 2,1")
    try:
        return float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"not numbers: {text!r}") from None


def _speed_profile(text: str) -> list[tuple[float, float]]:
    pts = []
    for item in text.split(","):
        try:
            d, v = item.split(":")
            pts.append((float(d), float(v)))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"speed profile items must be distance_m:speed_kmh, got {item!r}") from None
    if len(pts) < 2:
        raise argparse.ArgumentTypeError("a speed profile needs at least two points")
    return pts


def _defect(text: str) -> dict:
    # kind:at_m:amplitude_mm:length_m, e.g. dip:400:8:5  hump:300:5:3  kink:600:6:8
    try:
        kind, at, amp, length = text.split(":")
        return {"type": kind, "at_m": float(at), "amplitude_mm": float(amp), "length_m": float(length)}
    except ValueError:
        raise argparse.ArgumentTypeError("defect must be type:at_m:amplitude_mm:length_m (type dip|hump|kink)") from None


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate a run over a random FRA-class track: log v1 + metadata + truth",
        description=("Generate independent vertical and lateral FRA-class profiles, run the 6DOF (or 4DOF) "
                     "vehicle models over them and write the device log (log v1), its sidecar JSON "
                     "(<base>.json) and the truth file (<base>.truth.csv)."),
    )
    p.add_argument("--out", type=Path, required=True, help="log to write (.csv or .csv.gz)")
    p.add_argument("--length-m", type=float, default=1000.0, help="distance covered by the log [1000]")
    p.add_argument("--speed-kmh", type=float, default=90.0, help="constant speed [90]")
    p.add_argument("--speed-profile", type=_speed_profile,
                   help="speed varying with distance: d1:v1,d2:v2,... (m:km/h, linear between points)")
    p.add_argument("--fra-class", type=int, default=4, help="FRA class of the generated profiles [4]")
    p.add_argument("--psd-convention", choices=("dissertation", "fra-standard"), default="dissertation",
                   help="PSD table: dissertation Table 3.2 (classes 4-6) or the standard FRA table (1-6)")
    p.add_argument("--fs-hz", type=float, default=100.0, help="sample rate [100]")
    p.add_argument("--noise-pct", type=float, default=5.0, help="eq. 3.33 noise, %% of signal SD [5]")
    p.add_argument("--seed", type=int, default=None, help="random seed (profiles, noise, GNSS)")
    p.add_argument("--vehicle", default="narrow-gauge-local", help="vehicle preset or parameter JSON")
    p.add_argument("--model", choices=("6dof", "4dof"), default="6dof", help="response model [6dof]")
    p.add_argument("--tilt-deg", type=_pair, default=(0.0, 0.0), help="mounting tilt about x,y in degrees [0,0]")
    p.add_argument("--convention", choices=("ios", "android"), default="ios", help="accelerometer sign convention")
    p.add_argument("--sensor-x-m", type=float, default=None, help="sensor forward of car-body centre [l_c]")
    p.add_argument("--sensor-on", choices=("car_body", "front_bogie"), default="car_body",
                   help="body carrying the device [car_body]")
    p.add_argument("--heading-deg", type=float, default=0.0, help="GNSS course (straight line) [0 = north]")
    p.add_argument("--start", type=_pair, default=(35.0, 135.0), help="start lat,lon [35,135]")
    p.add_argument("--defect", type=_defect, action="append", default=[],
                   help="inject a defect type:at_m:amplitude_mm:length_m (repeatable), e.g. dip:400:8:5")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if not (args.out.name.endswith(".csv") or args.out.name.endswith(".csv.gz")):
        print("error: --out must end in .csv or .csv.gz", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    try:
        result = simulate_run(
            args.out, vehicle=args.vehicle, length_m=args.length_m,
            speed_kmh=args.speed_profile if args.speed_profile else args.speed_kmh,
            fra_class=args.fra_class, convention=args.psd_convention, fs_hz=args.fs_hz,
            noise_pct=args.noise_pct, seed=args.seed, tilt_deg=args.tilt_deg, acc_convention=args.convention,
            defects=args.defect, model=args.model, sensor_x_m=args.sensor_x_m, heading_deg=args.heading_deg,
            sensor_on=args.sensor_on,
            start_lat_lon=args.start,
        )
    except (ValueError, ParameterError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    s = result["summary"]
    print(json.dumps({"log": str(result["log"]), "metadata": str(result["metadata"]),
                      "truth": str(result["truth"]), "length_m": s["length_m"],
                      "duration_s": s["t_end_s"], "speed_kmh_mean": round(s["speed_kmh_mean"], 3)}))
    return 0
