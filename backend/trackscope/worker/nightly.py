"""Re-analysis of runs whose inputs or algorithm version changed (nightly job and ``trackscope reanalyze``).

Each selected run is analysed by :func:`trackscope.worker.jobs.execute` in one of ``parallelism``
child processes; the run's claim makes the job idempotent (a run that another worker is analysing is
skipped, a second start of the same nightly slot does nothing), and the outcome is kept in ``jobs``.
"""

from __future__ import annotations

import datetime as dt
import logging
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from trackscope import ALGORITHM_VERSION
from trackscope.config import get_settings
from trackscope.db import calibration as calibration_db
from trackscope.db import models as m
from trackscope.db.session import session_scope
from trackscope.worker import condition, jobs, reporting

log = logging.getLogger("trackscope.nightly")


def stale_runs(url: str | None = None, *, include_all: bool = False) -> list[int]:
    """Ids of finished runs whose latest analysis used another algorithm version or other inputs.

    ``include_all`` selects every finished run (a forced re-analysis).
    """
    out: list[int] = []
    with session_scope(url) as db:
        runs = list(db.scalars(select(m.Run).where(m.Run.status.in_((m.DONE, m.FAILED))).order_by(m.Run.id)))
        for run in runs:
            if include_all:
                out.append(run.id)
                continue
            latest = db.scalar(select(m.Analysis).where(m.Analysis.run_id == run.id).order_by(m.Analysis.id.desc()))
            if latest is None:
                continue  # interrupted too often: not retried automatically
            current_hash = jobs.analysis_inputs(db, run)["inputs_hash"]
            if latest.algorithm_version != ALGORITHM_VERSION or latest.inputs_hash != current_hash:
                out.append(run.id)
    return out


def reanalyze(run_ids: list[int], *, parallelism: int = 2, kind: str = "manual", slot: str | None = None,
              url: str | None = None) -> dict[str, Any] | None:
    """Analyse ``run_ids`` with at most ``parallelism`` processes and record the outcome.

    Returns the job record as a dict, or None when ``slot`` was taken (the job already ran).
    """
    with session_scope(url) as db:
        job = m.JobRecord(kind=kind, slot=slot, status=m.RUNNING, n_selected=len(run_ids),
                          parallelism=max(1, parallelism))
        db.add(job)
        try:
            db.flush()
        except IntegrityError:
            db.rollback()
            log.info("job slot %s already taken; nothing to do", slot)
            return None
        job_id = job.id
    t0 = time.perf_counter()
    counts = {m.DONE: 0, m.FAILED: 0, "skipped": 0}
    errors: dict[str, str] = {}
    allow = (m.DONE, m.FAILED, m.QUEUED)
    if run_ids:
        env = jobs.settings_env()
        ctx = multiprocessing.get_context("spawn")
        with jobs.threads_per_process(max(1, parallelism)), ProcessPoolExecutor(max_workers=max(1, parallelism), mp_context=ctx, initializer=jobs.watch_parent,
                                 initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(jobs.execute_in_child, rid, kind, allow, env): rid for rid in run_ids}
            for fut in as_completed(futures):
                try:
                    counts[fut.result()] += 1
                except Exception as exc:  # a child died: the run's heartbeat stops, the sweep takes it over
                    counts[m.FAILED] += 1
                    errors[str(futures[fut])] = f"{type(exc).__name__}: {exc}"
    # rounded once, so that the stored rate, the stored time and the printed ones agree exactly
    elapsed_s = round(time.perf_counter() - t0, 3)
    analysed = counts[m.DONE] + counts[m.FAILED]
    rpm = analysed / (elapsed_s / 60.0) if elapsed_s > 0 and analysed else None
    with session_scope(url) as db:
        job = db.get(m.JobRecord, job_id)
        job.status = m.DONE
        job.finished_at = m.utcnow()
        job.n_done, job.n_failed, job.n_skipped = counts[m.DONE], counts[m.FAILED], counts["skipped"]
        job.runs_per_min = rpm
        job.details = {"run_ids": run_ids[:1000], "elapsed_s": round(elapsed_s, 3), "errors": errors}
        out = {"id": job.id, "kind": kind, "slot": slot, "n_selected": len(run_ids), "n_done": job.n_done,
               "n_failed": job.n_failed, "n_skipped": job.n_skipped, "parallelism": job.parallelism,
               "elapsed_s": round(elapsed_s, 3), "runs_per_min": rpm}
    # fused line conditions with re-analysed runs, or built by another fusion version, are rebuilt once
    out["conditions_recomputed"] = condition.recompute_stale(url)
    log.info("re-analysis job %s", out)
    return out


def nightly(url: str | None = None, now: dt.datetime | None = None) -> dict[str, Any] | None:
    """The scheduled job: re-analyse stale runs once per local calendar day."""
    now = now or dt.datetime.now()
    slot = f"nightly-{now:%Y-%m-%d}"
    # vehicles with new runs get a new calibration version first: their runs' inputs change with it
    calibration_db.recalibrate_all(url)
    job = reanalyze(stale_runs(url), parallelism=get_settings().nightly_parallelism, kind="nightly", slot=slot,
                    url=url)
    if job is not None:  # re-analysed runs got their reports from the worker hook; the rest are refreshed here
        job["reports"] = reporting.refresh_reports(url)
    return job
