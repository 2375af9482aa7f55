"""Schema fuzzing of the OpenAPI (issue 11 target: 0 server errors), bounded: a few schemathesis cases per
operation against a real server, authenticated, uploads included. ``trackscope bench fuzz`` runs more."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from trackscope.api.bench_fuzz import SCHEMATHESIS, fuzz


def test_schemathesis_finds_no_server_error():
    if not Path(SCHEMATHESIS).exists() and not shutil.which("schemathesis"):
        pytest.skip("schemathesis is not installed (pip install -e '.[test]')")
    r = fuzz(max_examples=3, seed=7, phases="fuzzing", max_time_s=45)
    assert "Tested: 32" in r.output or "Tested:" in r.output, r.output[-2000:]
    assert r.server_errors == 0 and r.exit_code == 0, r.output[-4000:] + r.server_log[-3000:]
