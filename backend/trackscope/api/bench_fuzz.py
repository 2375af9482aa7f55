"""``trackscope bench fuzz``: schema fuzzing of the OpenAPI with schemathesis (issue 11 target: 0 server errors).

A real ``trackscope serve`` (SQLite in a temporary folder) with a line, an analysed run and an admin API
key; schemathesis generates requests for every documented operation, uploads included (their multipart
bodies are in the schema), authenticated with the key, and checks that no answer is a server error.
Also the server's own log is searched for tracebacks.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from trackscope.api.bench_load import Server, _setup, api_keys, store_analysed_run
from trackscope.db import repo
from trackscope.db.session import session_scope

SCHEMATHESIS = str(Path(sys.executable).with_name("schemathesis"))


@dataclass
class FuzzResult:
    exit_code: int
    output: str
    server_log: str

    @property
    def server_errors(self) -> int:
        """Server errors schemathesis reported, plus unhandled errors in the server's log."""
        m = re.search(r"(\d+)\s+(?:unique\s+)?failures?", self.output)
        return (int(m.group(1)) if m and self.exit_code else 0) + self.server_log.count("Traceback")

    @property
    def operations(self) -> str:
        m = re.search(r"API Operations:\s*\n?(.*)", self.output)
        return m.group(1).strip() if m else "?"


def fuzz(max_examples: int = 20, seed: int = 1, phases: str = "examples,coverage,fuzzing",
         max_time_s: float | None = None) -> FuzzResult:
    """Run schemathesis against a fresh server; see the module docstring."""
    work = Path(tempfile.mkdtemp(prefix="ts-bench-fuzz-"))
    url = _setup(None, work)
    with session_scope(url) as db:
        repo.upsert_line(db, {"code": "FZ", "name": "fuzz", "stations": [
            {"code": "A", "chainage_m": 0.0}, {"code": "B", "chainage_m": 2000.0}]})
    store_analysed_run(url, length_km=2.0)
    key = api_keys(url, 1, "admin")[0]
    server = Server(work, None, args=("--no-worker", "--log-level", "warning"))
    try:
        server.wait_healthy()
        cmd = [SCHEMATHESIS, "run", f"{server.base}/api/v1/openapi.json", "-H", f"X-API-Key: {key}",
               "--checks", "not_a_server_error", "--max-examples", str(max_examples), "--seed", str(seed),
               "--phases", phases, "--workers", "1", "--request-timeout", "60", "--no-color"]
        if max_time_s:
            cmd += ["--max-time", str(max_time_s)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
        return FuzzResult(proc.returncode, proc.stdout + proc.stderr, server.output())
    finally:
        server.stop()


def print_fuzz(r: FuzzResult) -> bool:
    tail = "\n".join(r.output.strip().splitlines()[-25:])
    print(f"Schema fuzzing (schemathesis, authenticated as admin, all operations incl. uploads):\n{tail}")
    print(f"  server errors: {r.server_errors} (target 0: {'met' if r.server_errors == 0 else 'NOT met'}); "
          f"tracebacks in the server log: {r.server_log.count('Traceback')}")
    return r.server_errors == 0
