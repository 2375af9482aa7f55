"""The real server under many more concurrent clients than it has slots and database connections (issue 11
§1), on SQLite and PostgreSQL: no 500, a fast 503 with Retry-After for the excess, health and admin
answer, uploads made meanwhile are stored, and one API key cannot starve another (429 for the greedy).

Lanes are made small here (2 API requests at once, 6 waiting) so that a few dozen clients overload them
within seconds; ``trackscope bench load`` measures the real figures."""

from __future__ import annotations

import random
import threading

import httpx
import pytest
from conftest import make_log

from trackscope.api.bench_load import Server, api_keys, read_paths, run_phase, store_analysed_run, store_run_row

LANES = {"TRACKSCOPE_WEB_CONCURRENCY": "2", "TRACKSCOPE_WEB_QUEUE": "6", "TRACKSCOPE_QUEUE_WAIT_S": "5",
         "TRACKSCOPE_CLIENT_CONCURRENCY": "4", "TRACKSCOPE_DB_POOL_TIMEOUT_S": "5"}


@pytest.fixture()
def loaded_server(service_db, tmp_path):
    run_id = store_analysed_run(service_db, length_km=5.0)
    for i in range(30):
        store_run_row(service_db, f"listed {i}\n".encode(), f"l{i}.csv")
    keys = api_keys(service_db, 14, "viewer")
    admin, engineer = api_keys(service_db, 1, "admin")[0], api_keys(service_db, 1, "engineer")[0]
    server = Server(tmp_path, service_db, extra_env=LANES, args=("--no-worker",))
    try:
        server.wait_healthy()
        yield server, run_id, keys, admin, engineer
    finally:
        server.stop()


def test_overload_is_shed_fast_without_500_and_no_client_starves_the_others(loaded_server):
    server, run_id, keys, admin, engineer = loaded_server
    rng = random.Random(3)
    uploads = [make_log(12, seed=900 + i) for i in range(3)]
    res = run_phase(server.base, keys[:12], 48, 6.0, lambda i: read_paths(run_id, 5000.0, random.Random(rng.random())),
                    admin_key=admin, upload_key=engineer, uploads=uploads, honour_retry_after=True,
                    clients_per_key=4, timeout_s=30.0)
    every = res.statuses("read") + res.statuses("health") + res.statuses("admin") + res.statuses("upload")
    assert not [s for s in every if s >= 500 and s != 503 or s == 0], every
    reads = res.statuses("read")
    assert reads[200] >= 10 and reads[503] >= 10, reads
    shed = [s for s in res.of("read") if s.status == 503]
    assert all(s.retry_after and int(s.retry_after) >= 1 for s in shed)
    assert res.latency_ms("read", 0.5, 503) < 1000  # turned away at once, not after a stall
    assert set(res.statuses("health")) == {200} and res.latency_ms("health", 0.95) < 1500
    assert set(res.statuses("admin")) == {200} and res.latency_ms("admin", 1.0) < 5000
    assert [s for s, _ in res.uploads] == [201, 201, 201]

    # One greedy key (16 clients that ignore Retry-After) and, at the same time, a polite one with its own
    # key: the greedy key holds at most its share of slots and queue (429 beyond it), the polite one is served.
    out = {}

    def hammer():
        out["greedy"] = run_phase(server.base, [keys[12]], 16, 6.0,
                                  lambda i: read_paths(run_id, 5000.0, random.Random(i)), health=False,
                                  honour_retry_after=False, clients_per_key=16, timeout_s=30.0)

    th = threading.Thread(target=hammer)
    th.start()
    polite = []
    with httpx.Client(base_url=server.base, headers={"X-API-Key": keys[13]}, timeout=30) as c:
        while th.is_alive() and len(polite) < 15:
            polite.append(c.get("/api/v1/runs?limit=50").status_code)
    th.join()
    assert out["greedy"].statuses("read")[429] > 0 and 500 not in out["greedy"].statuses("read")
    assert polite and set(polite) == {200}, polite
    log = server.output()
    assert "Traceback" not in log and "QueuePool" not in log and "pool exhausted" not in log, log[-3000:]


