"""Schema fuzzing of the OpenAPI (issue 11 target: 0 server errors), bounded: a few schemathesis cases per
operation against a real server, authenticated, uploads included. ``trackscope bench fuzz`` runs more."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from trackscope.api.bench_fuzz import SCHEMATHESIS, fuzz


def test_schemathesis_finds_no_server_error():
    if not Path(SCHEMATHESIS).exists() and not shutil.which("schemathesis"):
        pytest.skip("schemathesis is not installed (pip install -e '.[test]')")
    # 2 cases per operation reach every operation (66 of 66, 123 cases) in about 25 s; `trackscope bench
    # fuzz` runs the deep search (1358 cases).
    r = fuzz(max_examples=2, seed=7, phases="fuzzing")  # no --max-time: schemathesis fuzzes for all of it
    selected = re.search(r"Selected: (\d+)/(\d+)", r.output)
    tested = re.search(r"Tested: (\d+)", r.output)
    assert selected and tested, r.output[-2000:]
    assert int(tested.group(1)) == int(selected.group(2)) >= 60, r.output[-2000:]  # every operation
    assert r.server_errors == 0 and r.exit_code == 0, r.output[-4000:] + r.server_log[-3000:]
