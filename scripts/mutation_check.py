#!/usr/bin/env python3
"""Mutation check of the science tests: do they catch a deliberately broken analyser?

Each mutation is applied in the test process only (a pytest plugin that monkeypatches the loaded
modules before the tests are collected; nothing is written to the source tree), the chosen test
files are run, and the tests that fail under the mutation but pass without it are reported.

    .venv/bin/python scripts/mutation_check.py                      # every mutation, default files
    .venv/bin/python scripts/mutation_check.py --mutation profile-x0.8 --tests tests/test_pipeline.py
    .venv/bin/python scripts/mutation_check.py --markdown /tmp/mutations.md

Mutations (docs/verification.md):

* ``no-wheelbase-deconvolution``: every ``EstimatorOptions`` has ``wheelbase_deconvolution=False``;
* ``profile-x0.8``: every profile ``estimate_channel`` returns is scaled by 0.8;
* ``shift-1m``: every profile ``estimate_channel`` returns is moved 1 m further along its distance grid;
* ``down-lateral-sign``: ``analyze_run`` of a referenced down run returns the lateral profile (and
  its versine) with the opposite sign.

A mutation whose hook is missing (e.g. after a refactoring moved it) stops the run of that mutation
with a usage error, reported as "not applied" -- never as "caught".  Exit code 0 when every
mutation was applied and caught by at least one test, 1 otherwise.

When this file is loaded as a pytest plugin (``-p mutation_check``, with ``TRACKSCOPE_MUTATION``
set), it applies that mutation; that is how the command runs each one.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DEFAULT_TESTS = [
    "tests/test_pipeline.py", "tests/test_estimator.py", "tests/test_ingest_simulated.py",
    "tests/test_line_run.py", "tests/test_robustness.py", "tests/test_conventions.py",
    "tests/test_curves.py", "tests/test_reference.py", "tests/test_simulate.py",
    "tests/test_independent_truth.py",
]
ENV_MUTATION = "TRACKSCOPE_MUTATION"


# ---------------------------------------------------------------------------------------------- mutations
# The mutations import trackscope inside the functions: they run from pytest_configure, after
# tests/conftest.py has set the environment the service modules read at import time.
def _rebind(original, replacement) -> int:
    """Replace every module-level reference to ``original`` (``from x import f`` copies included)
    in the project's and the tests' modules; returns how many were replaced."""
    n = 0
    for name, mod in list(sys.modules.items()):
        path = str(getattr(mod, "__file__", "") or "")
        if not (name.startswith("trackscope") or path.startswith(str(REPO))):
            continue
        for attr, value in list(vars(mod).items()):
            if value is original:
                setattr(mod, attr, replacement)
                n += 1
    return n


def _wrap_estimate_channel(transform):
    from trackscope.estimation import estimator

    original = estimator.estimate_channel

    @functools.wraps(original)
    def mutated(*args, **kwargs):
        est = original(*args, **kwargs)
        est.profile_mm = transform(np.asarray(est.profile_mm, dtype=float), np.asarray(est.distance_m, dtype=float))
        return est

    return original, mutated


def _scaled(profile_mm, _distance_m):
    return 0.8 * profile_mm


def _shifted_1m(profile_mm, distance_m):
    if distance_m.size < 2:
        return profile_mm
    k = int(round(1.0 / float(np.median(np.diff(distance_m)))))
    out = np.full_like(profile_mm, np.nan)
    out[k:] = profile_mm[:-k]  # the value of the point at d is reported at d + 1 m
    return out


def _no_deconvolution():
    from trackscope.estimation.estimator import EstimatorOptions

    if "wheelbase_deconvolution" not in EstimatorOptions.__dataclass_fields__:
        raise LookupError("EstimatorOptions has no field wheelbase_deconvolution")
    original = EstimatorOptions.__post_init__

    def post_init(self):
        object.__setattr__(self, "wheelbase_deconvolution", False)
        original(self)

    EstimatorOptions.__post_init__ = post_init
    return None


def _down_lateral_sign():
    from trackscope import pipeline

    original = pipeline.analyze_run

    @functools.wraps(original)
    def mutated(*args, **kwargs):
        result = original(*args, **kwargs)
        if result.referenced and (result.summary or {}).get("direction") == "down":
            for col in ("lateral_mm", "lateral_versine_mm"):
                if col in result.profile:
                    result.profile[col] = -result.profile[col]
        return result

    return original, mutated


MUTATIONS = {
    "no-wheelbase-deconvolution": _no_deconvolution,
    "profile-x0.8": lambda: _wrap_estimate_channel(_scaled),
    "shift-1m": lambda: _wrap_estimate_channel(_shifted_1m),
    "down-lateral-sign": _down_lateral_sign,
}
_PENDING: list = []


def pytest_configure(config):
    """Plugin hook: apply ``$TRACKSCOPE_MUTATION`` before the test modules are imported."""
    name = os.environ.get(ENV_MUTATION)
    if not name:
        return
    try:
        pair = MUTATIONS[name]()
    except (KeyError, LookupError, AttributeError, ImportError) as exc:
        raise pytest.UsageError(f"mutation {name!r} could not be applied: {exc!r}") from exc
    if pair is not None:
        original, replacement = pair
        if _rebind(original, replacement) == 0:
            raise pytest.UsageError(f"mutation {name!r}: no module refers to {original.__qualname__}")
        _PENDING.append(pair)


def pytest_collection_modifyitems(session, config, items):
    """Plugin hook: the test modules are imported now; rebind their own copies too."""
    for original, replacement in _PENDING:
        _rebind(original, replacement)


# ---------------------------------------------------------------------------------------------- command
def _run(mutation: str | None, tests: list[str], extra: list[str], workdir: Path) -> dict:
    tag = mutation or "none"
    junit = workdir / f"{tag}.xml"
    acc_log = workdir / f"{tag}.jsonl"
    env = dict(os.environ)
    env.pop(ENV_MUTATION, None)
    if mutation:
        env[ENV_MUTATION] = mutation
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parent), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["TRACKSCOPE_ACCURACY_LOG"] = str(acc_log)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "mutation_check",
           f"--junitxml={junit}", *extra, *tests]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if not junit.exists():  # usage error: the mutation could not be applied
        return {"mutation": tag, "applied": False, "seconds": seconds,
                "message": (proc.stderr.strip() or proc.stdout.strip()).splitlines()[-1:] or ["?"]}
    failed, passed = [], []
    for case in ET.parse(junit).getroot().iter("testcase"):
        cid = f"{case.get('classname', '').replace('.', '/')}.py::{case.get('name')}"
        if case.find("failure") is not None or case.find("error") is not None:
            failed.append(cid)
        elif case.find("skipped") is None:
            passed.append(cid)
    scores = [json.loads(line) for line in acc_log.read_text().splitlines()] if acc_log.exists() else []
    return {"mutation": tag, "applied": True, "failed": failed, "passed": passed, "seconds": seconds,
            "scores": scores}


def _short(test_id: str) -> str:
    """``tests/test_x.py::test_y[p]`` -> ``test_x.py::test_y[p]`` (parameters may contain '/')."""
    path, _, name = test_id.partition("::")
    return f"{Path(path).name}::{name}"


def _markdown(baseline: dict, results: list[dict], command: str) -> str:
    lines = [f"`{command}`", "",
             f"Baseline (no mutation): {len(baseline['passed'])} passed, {len(baseline['failed'])} failed"
             + (": " + ", ".join(f"`{_short(t)}`" for t in baseline["failed"]) if baseline["failed"] else "") + ".", "",
             "| mutation | tests that fail only under it | by file |", "|---|---|---|"]
    details = []
    for r in results:
        if not r["applied"]:
            lines.append(f"| {r['mutation']} | **not applied**: {r['message'][0]} | |")
            continue
        new = [t for t in r["failed"] if t not in baseline["failed"]]
        per_file: dict[str, int] = {}
        for t in new:
            f = Path(t.partition("::")[0]).name
            per_file[f] = per_file.get(f, 0) + 1
        by_file = ", ".join(f"{f} {n}" for f, n in per_file.items()) or "**none: not caught**"
        lines.append(f"| {r['mutation']} | {len(new)} | {by_file} |")
        details.append(f"* **{r['mutation']}**: " + (", ".join(f"`{_short(t)}`" for t in new) or "none"))
    return "\n".join(lines + ["", "Failing tests:", ""] + details)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mutation", action="append", choices=sorted(MUTATIONS), help="default: all")
    p.add_argument("--tests", nargs="+", default=DEFAULT_TESTS, help="test files or node ids (default: the science tests)")
    p.add_argument("--markdown", help="also write the table to this file")
    p.add_argument("--json", dest="json_path", help="write every run's failures and scores as JSON")
    p.add_argument("--render", metavar="JSON", help="only print the table of an earlier --json file")
    p.add_argument("pytest_args", nargs="*", help="after --: passed to pytest")
    args = p.parse_args(argv)
    mutations = args.mutation or list(MUTATIONS)
    command = "scripts/mutation_check.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.render:
        stored = json.loads(Path(args.render).read_text(encoding="utf-8"))
        print(_markdown(stored["baseline"], stored["mutations"], stored.get("command", command)))
        return 0
    with tempfile.TemporaryDirectory(prefix="trackscope-mutants-") as tmp:
        work = Path(tmp)
        print(f"baseline: {len(args.tests)} test files ...", file=sys.stderr, flush=True)
        baseline = _run(None, args.tests, args.pytest_args, work)
        if not baseline["applied"]:
            print(f"the baseline run did not start: {baseline['message']}", file=sys.stderr)
            return 2
        print(f"  {len(baseline['passed'])} passed, {len(baseline['failed'])} failed in {baseline['seconds']:.0f} s",
              file=sys.stderr, flush=True)
        results = []
        for m in mutations:
            print(f"mutation {m} ...", file=sys.stderr, flush=True)
            r = _run(m, args.tests, args.pytest_args, work)
            results.append(r)
            if r["applied"]:
                new = [t for t in r["failed"] if t not in baseline["failed"]]
                print(f"  {len(new)} tests fail only under it ({r['seconds']:.0f} s)", file=sys.stderr, flush=True)
            else:
                print(f"  not applied: {r['message']}", file=sys.stderr, flush=True)
    table = _markdown(baseline, results, command.strip())
    print(table)
    if args.markdown:
        Path(args.markdown).write_text(table + "\n", encoding="utf-8")
    if args.json_path:
        Path(args.json_path).write_text(json.dumps({"command": command.strip(), "baseline": baseline, "mutations": results},
                                                   indent=1, default=float),
                                        encoding="utf-8")
    ok = all(r["applied"] and any(t not in baseline["failed"] for t in r["failed"]) for r in results)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
