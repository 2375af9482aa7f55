"""``trackscope observability``: observability tables in the shape of dissertation Tables 2.1-2.8.

For each model: one table per formulation group, rows = measurement sets, columns = the observable
states (Table 2.1/2.3/2.5/2.7 shape for the chapter-2 baseline, Table 2.2/2.4/2.6/2.8 shape with one
column per approach). ``--minimal`` adds the inclusion-minimal sensor sets that make every ``r''``
observable. ``--json`` prints the same as one JSON document.
"""

from __future__ import annotations

import argparse
import json
import sys

from trackscope.estimation.models import MODEL_NAMES, build_model
from trackscope.estimation.observability import analyze, minimal_sensor_sets
from trackscope.estimation.params import ParameterError, load_vehicle
from trackscope.estimation.statespace import FORMULATIONS, Sensor, build_state_space

#: Table order of chapter 2 (4dof-lateral has no table of its own: "same as 4DOF vertical").
TABLE_MODELS = ("6dof-vertical", "4dof-vertical", "6dof-lateral", "4dof-lateral", "7dof")
TABLE_NUMBERS = {
    "6dof-vertical": ("2.1", "2.2"),
    "4dof-vertical": ("2.3", "2.4"),
    "6dof-lateral": ("2.5", "2.6"),
    "4dof-lateral": ("(2.4.4)", "(2.4.4)"),
    "7dof": ("2.7", "2.8"),
}

#: The measurement rows of the dissertation's tables.
_DISSERTATION_ROWS = {
    "6dof": [
        "car_body:acc,car_body:rate,front_bogie:rate,rear_bogie:rate",
        "front_bogie:acc,rear_bogie:acc,front_bogie:rate,rear_bogie:rate",
        "car_body:acc,car_body:rate,front_bogie:acc,rear_bogie:acc,front_bogie:rate,rear_bogie:rate",
    ],
    "4dof": [
        "car_body:acc,car_body:rate",
        "front_bogie:acc,rear_bogie:acc",
        "car_body:acc,car_body:rate,front_bogie:acc,rear_bogie:acc",
    ],
    "7dof": [
        "car_body:acc,car_body:rate[roll],car_body:rate[pitch],front_bogie_left:acc,front_bogie_right:acc,"
        "rear_bogie_left:acc,rear_bogie_right:acc",
        "car_body:rate[roll],car_body:rate[pitch],front_bogie_left:acc,front_bogie_right:acc,"
        "rear_bogie_left:acc,rear_bogie_right:acc",
        "car_body:acc,car_body:rate[roll],car_body:rate[pitch]",
        "car_body:rate[roll],car_body:rate[pitch]",
        "car_body:acc,front_bogie_left:acc,front_bogie_right:acc,rear_bogie_left:acc,rear_bogie_right:acc",
        "front_bogie_left:acc,front_bogie_right:acc,rear_bogie_left:acc,rear_bogie_right:acc",
    ],
}


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "observability",
        help="observability of the vehicle models (tables like dissertation Tables 2.1-2.8)",
        description=(
            "Rank of the observability matrix and the observable states (column exclusion, "
            "dissertation section 2.2.3) for each vehicle model, formulation and sensor set."
        ),
    )
    p.add_argument("--model", action="append", metavar="MODEL",
                   help="4dof-vertical, 4dof-lateral, 6dof-vertical, 6dof-lateral, 7dof or all "
                        "(repeatable; default all)")
    p.add_argument("--vehicle", default=None,
                   help="vehicle preset or parameter JSON file (default narrow-gauge-local)")
    p.add_argument("--formulation", default="augmented,a,b",
                   help="comma list of conventional, augmented, a, b (default augmented,a,b: the "
                        "chapter-2 baseline table and the two approaches side by side)")
    p.add_argument("--sensors", action="append", metavar="SET",
                   help="a measurement set, e.g. car_body:acc,car_body:rate,front_bogie:acc@1.125 "
                        "(repeatable; default the dissertation's rows)")
    p.add_argument("--minimal", action="store_true",
                   help="also enumerate the minimal sensor sets that make every r'' observable (a and b)")
    p.add_argument("--candidates", metavar="SET",
                   help="sensors --minimal chooses from, e.g. car_body:acc@7.2,car_body:rate,front_bogie:acc "
                        "(default: one accelerometer and one gyro at the centre of every body)")
    p.add_argument("--method", choices=("exact", "svd"), default="exact",
                   help="exact rational arithmetic (default) or floating-point SVD")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


def _prime(name: str) -> str:
    """``theta_c_dot`` -> ``theta_c'``; ``r_1_ddot`` -> ``r_1''``."""
    if name.endswith("_ddot"):
        return name[:-5] + "''"
    if name.endswith("_dot"):
        return name[:-4] + "'"
    return name


def _sensor_symbol(model, sensor) -> str:
    """Dissertation-style symbol of a sensor: ``z_c''`` for an accelerometer, ``theta_c'`` for a gyro."""
    bi = model.body_index[sensor.body]
    if sensor.kind == "acc":
        s = model.dof_names[bi["translation"]] + "''"
        if sensor.x_m or sensor.y_m:
            s += f"@{sensor.x_m:g}" + (f",{sensor.y_m:g}" if sensor.y_m else "")
        return s
    key = "roll" if sensor.axis == "roll" else "rotation"
    return model.dof_names[bi[key]] + "'"


def _default_rows(model_name: str) -> list[str]:
    return _DISSERTATION_ROWS["7dof" if model_name == "7dof" else model_name.split("-")[0]]


def _format_table(title: str, header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(header[i]), *(len(r[i]) for r in rows)) if rows else len(header[i]) for i in range(len(header))]
    line = lambda cells: " | ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    out = [title, line(header), "-+-".join("-" * w for w in widths)]
    out += [line(r) for r in rows]
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    try:
        vehicle = load_vehicle(args.vehicle)
    except ParameterError as exc:
        print(f"trackscope observability: {exc}", file=sys.stderr)
        return 2
    models = []
    for m in args.model or ["all"]:
        for name in (TABLE_MODELS if m == "all" else [m]):
            if name not in MODEL_NAMES:
                print(f"trackscope observability: unknown model {name!r}; choose from "
                      f"{', '.join(MODEL_NAMES)} or all", file=sys.stderr)
                return 2
            if name not in models:
                models.append(name)
    formulations = [f.strip() for f in args.formulation.split(",") if f.strip()]
    bad = [f for f in formulations if f not in FORMULATIONS]
    if bad or not formulations:
        print(f"trackscope observability: unknown formulation {', '.join(bad) or '(none)'}; "
              f"choose from {', '.join(FORMULATIONS)}", file=sys.stderr)
        return 2

    doc = {"vehicle": vehicle.name, "method": args.method, "models": []}
    text = []
    for name in models:
        try:
            model = build_model(vehicle, name)
            exact_model = build_model(vehicle, name, exact=True) if args.method == "exact" else model
            set_texts = args.sensors or _default_rows(name)
            sets = [[Sensor.parse(s) for s in st.split(",") if s.strip()] for st in set_texts]
            candidates = None
            if args.candidates:
                candidates = [Sensor.parse(s) for s in args.candidates.split(",") if s.strip()]
            for st in sets + [candidates or []]:
                for s in st:
                    build_state_space(model, "a", [s])  # validates the sensor against this model
        except (ParameterError, ValueError) as exc:
            print(f"trackscope observability: {name}: {exc}", file=sys.stderr)
            return 2
        entry = {"model": name, "rows": []}
        for st in sets:
            row = {"measurements": [s.label for s in st], "symbols": [_sensor_symbol(model, s) for s in st],
                   "results": {}}
            for f in formulations:
                res = analyze(build_state_space(exact_model, f, st), method=args.method)
                row["results"][f] = res.to_dict()
            entry["rows"].append(row)
        if args.minimal:
            entry["minimal_sensor_sets"] = {}
            for f in formulations:
                if f not in ("a", "b"):
                    continue
                found = minimal_sensor_sets(exact_model, f, method=args.method, candidates=candidates)
                entry["minimal_sensor_sets"][f] = [[s.label for s in st] for st in found]
        doc["models"].append(entry)

        if args.json:
            continue
        base, approach = TABLE_NUMBERS[name]
        groups = [("augmented", base), ("conventional", base)]
        for f, tab in groups:
            if f in formulations:
                title = f"Table {tab} shape -- {name}, formulation {f}, vehicle {vehicle.name}"
                rows = [[" ".join(r["symbols"]), _obs_text(r["results"][f])] for r in entry["rows"]]
                text.append(_format_table(title, ["Measurements", "Observable states"], rows))
        app = [f for f in ("a", "b") if f in formulations]
        if app:
            title = f"Table {approach} shape -- {name}, proposed approaches, vehicle {vehicle.name}"
            header = ["Measurements"] + [f"Approach ({f})" for f in app]
            rows = [[" ".join(r["symbols"])] + [_obs_text(r["results"][f]) for f in app] for r in entry["rows"]]
            text.append(_format_table(title, header, rows))
        if args.minimal:
            for f, found in entry["minimal_sensor_sets"].items():
                lines = [f"Minimal sensor sets making every r'' observable -- {name}, approach ({f}):"]
                lines += ["  " + " ".join(_sensor_symbol(model, Sensor.parse(s)) for s in st) for st in found] or ["  none"]
                text.append("\n".join(lines))
    if args.json:
        json.dump(doc, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print("\n\n".join(text))
    return 0


def _obs_text(result: dict) -> str:
    states = " ".join(_prime(s) for s in result["observable_states"]) or "Nil"
    return f"{states}  [rank {result['rank']}/{result['n_states']}]"
