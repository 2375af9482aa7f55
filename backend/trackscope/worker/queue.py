"""The work queue: Huey (SqliteHuey in the data dir by default, RedisHuey for ``redis://`` URLs).

Tasks carry only a run id; the run's state lives in the database (see :mod:`trackscope.worker.jobs`).
The periodic nightly task is scheduled from ``TRACKSCOPE_NIGHTLY_CRON`` in local time.

The Huey instance and its tasks are built from the settings on first use (:func:`get_queue`), so importing
this module reads no settings: commands apply ``--data-dir`` / ``--database-url`` first.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from huey import RedisHuey, SqliteHuey, crontab

from trackscope.config import get_settings
from trackscope.worker import jobs
from trackscope.worker.nightly import nightly

log = logging.getLogger("trackscope.queue")


def make_huey(url: str, name: str = "trackscope"):
    """A Huey for a queue URL (``sqlite:///path`` or ``redis://host:port/db``).

    Task results are not kept (the database holds the outcome), so the queue does not grow."""
    if url.startswith(("redis://", "rediss://", "unix://")):
        return RedisHuey(name, url=url, utc=False, results=False)
    if url.startswith("sqlite:///"):
        return SqliteHuey(name, filename=url[len("sqlite:///"):], utc=False, results=False)
    raise ValueError(f"unsupported TRACKSCOPE_QUEUE_URL {url!r} (sqlite:///path or redis://...)")


def parse_cron(expr: str):
    """``"m h dom mon dow"`` -> huey crontab (local time)."""
    parts = expr.split()
    if len(parts) != 5:
        raise ValueError(f"TRACKSCOPE_NIGHTLY_CRON must have 5 fields, got {expr!r}")
    minute, hour, day, month, dow = parts
    return crontab(minute=minute, hour=hour, day=day, month=month, day_of_week=dow)


# Embedded mode: analyses run in child processes so that the web app in the same process stays responsive.
_pool: ProcessPoolExecutor | None = None
_pool_lock = threading.Lock()


def _start_child(parent_pid: int, nice: int) -> None:
    """Initializer of the analysis processes: lower their priority by ``nice`` (batch work: the web
    process of the same service gets a core first) and watch the parent."""
    if nice > 0:
        try:
            os.nice(nice)
        except (AttributeError, OSError):  # no nice() on this platform
            pass
    jobs.watch_parent(parent_pid)


def _new_pool(n: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_start_child, initargs=(os.getpid(), get_settings().analysis_nice))


def use_process_pool(n: int) -> None:
    """Make tasks run analyses in a pool of ``n`` spawned processes (embedded worker)."""
    global _pool
    with _pool_lock:
        if _pool is None and n > 0:
            _pool = _new_pool(n)
            # Start the children now and let them import the numerics, so the first upload does not wait.
            with jobs.threads_per_process(n):
                for _ in range(n):
                    _pool.submit(jobs.warm_up)


def shutdown_pool() -> None:
    global _pool
    with _pool_lock:
        if _pool is not None:
            # Stop analyses in progress too: their runs' heartbeats stop and the sweep re-queues them.
            procs = list((getattr(_pool, "_processes", None) or {}).values())
            _pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                if proc.is_alive():
                    proc.terminate()
            for proc in procs:
                proc.join(timeout=5)
            _pool = None


def _replace_broken_pool(broken: ProcessPoolExecutor) -> None:
    """A child died (killed, out of memory): start a fresh pool; the run's heartbeat has stopped, so the
    sweep hands it to the queue again (and gives up after TRACKSCOPE_MAX_ATTEMPTS)."""
    global _pool
    with _pool_lock:
        if _pool is broken:
            n = broken._max_workers
            broken.shutdown(wait=False, cancel_futures=True)
            _pool = _new_pool(n)


def _analyze(run_id: int, trigger: str = "upload") -> str:
    """Analyse one queued run (no-op if another worker has it or it is not queued)."""
    pool = _pool
    if pool is not None:
        try:
            return pool.submit(jobs.execute_in_child, run_id, trigger, ("queued",), jobs.settings_env()).result()
        except BrokenProcessPool:
            log.warning("analysis process of run %s died; the sweep will hand the run on", run_id)
            _replace_broken_pool(pool)
            return "crashed"
    return jobs.execute(run_id, trigger=trigger)


def _nightly() -> Any:
    """The nightly re-analysis (:func:`trackscope.worker.nightly.nightly`)."""
    return nightly()


@dataclass(frozen=True)
class Queue:
    """The process' Huey and its two tasks (``analyze_task(run_id, trigger)`` enqueues; ``nightly_task`` is
    periodic)."""

    huey: Any
    analyze_task: Any
    nightly_task: Any


@lru_cache(maxsize=1)
def get_queue() -> Queue:
    """The queue of this process, built from the settings in effect at the first call."""
    s = get_settings()
    huey = make_huey(s.queue, s.queue_name)
    return Queue(huey=huey, analyze_task=huey.task(name="analyze_task")(_analyze),
                 nightly_task=huey.periodic_task(parse_cron(s.nightly_cron), name="nightly_task")(_nightly))


def enqueue(run_id: int, trigger: str = "upload") -> None:
    """Put a run on the queue (failures are logged: the sweep enqueues queued runs again)."""
    try:
        get_queue().analyze_task(run_id, trigger)
    except Exception as exc:
        log.warning("could not enqueue run %s: %s (the sweep will retry)", run_id, exc)
