"""Analysis jobs: claim a run, analyse it, write its results in one transaction.

The database is the truth about analysis state:

* :func:`claim` moves a run to ``running`` with a fresh ``claim_token`` by a conditional UPDATE, so at
  most one worker analyses a run at a time;
* while it works the worker refreshes ``heartbeat_at``; :func:`sweep` hands runs whose heartbeat stopped
  (worker killed) back to the queue, and re-enqueues queued runs whose queue message was lost;
* :func:`write_results` inserts the new analysis with its sections, exceedances and profile arrays and
  flips ``runs.current_analysis_id`` in the same transaction, but only while the claim token still
  matches; the superseded analysis' results are deleted in that transaction. A re-analysis therefore
  never duplicates or half-replaces results, and a zombie worker's late write is rejected.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import logging
import os
import socket
import threading
import time
import traceback
import uuid
from typing import Any

import numpy as np
from sqlalchemy import delete, or_, select, update

from trackscope import ALGORITHM_VERSION
from trackscope.config import get_settings, reset_settings
from trackscope.db import arrays, blobstore, repo, reporting
from trackscope.db import calibration as calibration_db
from trackscope.db import models as m
from trackscope.db.session import session_scope
from trackscope.estimation.params import PRESETS, load_vehicle
from trackscope.ingest.reader import LogError
from trackscope.pipeline import AnalysisOptions, analyze_run
from trackscope.results import PROFILE_COLUMNS
from trackscope.worker.reporting import after_analysis
from trackscope.worker import condition

log = logging.getLogger("trackscope.worker")
STAGES = ("parse", "orient", "distance", "filter", "sections")


class LostClaim(RuntimeError):
    """The run was handed to another worker while this one was still analysing it."""


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{threading.current_thread().name}"


# ---------------------------------------------------------------------------------------------- inputs
def resolve_vehicle(db, metadata: dict[str, Any]) -> Any:
    """The vehicle specification the service hands to the pipeline: a preset name, the parameters of a
    vehicle stored in the database (``vehicles`` table, by name), or the metadata's parameter object.

    A name that is neither is returned as an error marker; never a path (the service reads no files
    named by clients).
    """
    spec = metadata.get("vehicle")
    if spec is None or isinstance(spec, dict):
        return spec
    if not isinstance(spec, str):
        return {"__invalid__": f"metadata 'vehicle' must be a preset name or an object, got {type(spec).__name__}"}
    if spec in PRESETS:
        return spec
    row = db.scalar(select(m.Vehicle).where(m.Vehicle.name == spec))
    if row is not None:
        return dict(row.params)
    return {"__invalid__": f"unknown vehicle {spec!r}: not a preset ({', '.join(sorted(PRESETS))}) "
                          "nor a stored vehicle"}


def _vehicle_params(spec: Any) -> Any:
    if isinstance(spec, dict) and "__invalid__" in spec:
        return spec
    try:
        return load_vehicle(spec).to_dict()
    except ValueError as exc:  # an invalid vehicle fails the analysis later with the loader's message
        return {"invalid": repr(spec), "error": str(exc)}


def analysis_inputs(db, run: m.Run) -> dict[str, Any]:
    """What an analysis of ``run`` depends on (besides the raw file and the algorithm version).

    Returns a dict with ``line`` (row or None), ``reference`` (row or None), ``options`` and
    ``inputs_hash`` = SHA-256 over vehicle parameters, line definition, reference, options and metadata.
    """
    line = db.scalar(select(m.Line).where(m.Line.code == run.line_code)) if run.line_code else None
    ref = repo.current_reference(db, line.id) if line is not None else None
    metadata = run.metadata_json or {}
    vehicle = resolve_vehicle(db, metadata)
    # the vehicle's stored calibration and the calibration on/off settings are inputs too (issue 14)
    options = AnalysisOptions(vehicle=vehicle, **calibration_db.calibration_options(db, run))
    digest = repo.sha256_json({
        "vehicle": _vehicle_params(vehicle),
        "line": line.definition_sha256 if line else None,
        "reference": ref.sha256 if ref else None,
        "options": repo.jsonable(options.to_dict()),
        "metadata": metadata,
    })
    return {"line": line, "reference": ref, "options": options, "inputs_hash": digest}


# ---------------------------------------------------------------------------------------------- claim
def claim(run_id: int, *, allow_from: tuple[str, ...] = (m.QUEUED,), url: str | None = None) -> str | None:
    """Atomically take a run for analysis; returns the claim token, or None if someone else has it.

    A ``running`` run whose heartbeat is older than ``stale_after_s`` can be taken over.
    """
    s = get_settings()
    token = uuid.uuid4().hex
    now = m.utcnow()
    stale = now - dt.timedelta(seconds=s.stale_after_s)
    cond = or_(m.Run.status.in_(allow_from), (m.Run.status == m.RUNNING) & (m.Run.heartbeat_at < stale))
    with session_scope(url) as db:
        res = db.execute(
            update(m.Run).where(m.Run.id == run_id, cond).values(
                status=m.RUNNING, claim_token=token, claimed_by=worker_name(), heartbeat_at=now,
                stage=STAGES[0], progress=0.0, attempts=m.Run.attempts + 1,
            ).execution_options(synchronize_session=False)
        )
        return token if res.rowcount == 1 else None


class _Reporter:
    """Progress callback + heartbeat thread, both writing only while the claim is ours."""

    def __init__(self, run_id: int, token: str, url: str | None):
        self.run_id, self.token, self.url = run_id, token, url
        self._last = 0.0
        self._stage: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name=f"heartbeat-{run_id}", daemon=True)
        self.lost = False

    def _write(self, **values: Any) -> None:
        try:
            with session_scope(self.url) as db:
                res = db.execute(update(m.Run).where(m.Run.id == self.run_id, m.Run.claim_token == self.token)
                                 .values(heartbeat_at=m.utcnow(), **values)
                                 .execution_options(synchronize_session=False))
                if res.rowcount == 0:
                    self.lost = True
        except Exception as exc:  # the database may be restarting; the next beat retries
            log.warning("heartbeat of run %s failed: %s", self.run_id, exc)

    def _beat(self) -> None:
        interval = get_settings().heartbeat_s
        while not self._stop.wait(interval):
            self._write()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)

    def progress(self, stage: str, fraction: float) -> None:
        """Pipeline progress callback: overall progress = (stage index + fraction) / 5."""
        now = time.monotonic()
        if stage == self._stage and now - self._last < 0.5 and fraction < 1.0:
            return
        self._stage, self._last = stage, now
        i = STAGES.index(stage) if stage in STAGES else 0
        self._write(stage=stage, progress=round((i + min(max(fraction, 0.0), 1.0)) / len(STAGES), 4))
        if self.lost:
            raise LostClaim(f"run {self.run_id} was taken over by another worker")


# ---------------------------------------------------------------------------------------------- write
def _section_row(run: m.Run, sec: Any, line_code: str | None) -> m.SectionResultRow:
    d = repo.jsonable(sec.to_dict())
    sds = d.get("sd_200m") or []

    def _max(key: str) -> float | None:
        vals = [s.get(key) for s in sds if s.get(key) is not None]
        return max(vals) if vals else None

    def _peak(channel: str) -> float | None:
        # The section's largest |10 m versine|, whether or not it exceeded a level (the exceedance peaks
        # left it empty for a section within tolerance and mixed in the peaks of 200 m SD exceedances).
        v = (d.get("max_abs_versine_mm") or {}).get(channel)
        return float(v) if v is not None else None

    return m.SectionResultRow(
        run_id=run.id, line_code=line_code, section_code=sec.code, start_m=float(sec.start_m),
        end_m=float(sec.end_m), covered_m=float(sec.covered_m or 0.0),
        sd_max_vertical_mm=_max("vertical_sd_mm"), sd_max_lateral_mm=_max("lateral_sd_mm"),
        worst_peak_vertical_mm=_peak("vertical"), worst_peak_lateral_mm=_peak("lateral"),
        worst_level=sec.worst_level, n_exceedances=len(sec.exceedances), fra_class=d.get("fra_class") or {},
        max_abs_versine_mm=d.get("max_abs_versine_mm") or {}, scores=d.get("scores"), data=d,
    )


def _section_of(position_m: float, sections: list[Any]) -> str | None:
    for s in sections:
        if s.start_m <= position_m <= s.end_m:
            return s.code
    return None


def write_results(run_id: int, token: str, result: Any, *, inputs_hash: str, options: Any, reference_id: int | None,
                  started_at: dt.datetime, trigger: str, url: str | None = None) -> int:
    """Store one AnalysisResult and make it the run's current analysis (one transaction).

    Raises :class:`LostClaim` (nothing written) when the claim token no longer matches.
    """
    profile = result.profile
    dist = profile["distance_m"].to_numpy(float) if len(profile) else np.zeros(0)
    grid = arrays.regular_grid(dist)
    with session_scope(url) as db:
        run = db.get(m.Run, run_id)
        if run is None or run.claim_token != token:
            raise LostClaim(f"run {run_id} is no longer claimed by this worker")
        an = m.Analysis(
            run_id=run_id, algorithm_version=ALGORITHM_VERSION, inputs_hash=inputs_hash,
            parameters=repo.jsonable(options.to_dict()), status=m.DONE, trigger=trigger, worker=worker_name(),
            reference_id=reference_id, started_at=started_at, finished_at=m.utcnow(),
            timings_s=repo.jsonable(result.timings_s), warnings=repo.jsonable(result.warnings),
            summary=repo.jsonable(result.summary), psd=repo.jsonable(result.psd), referenced=bool(result.referenced),
            n_points=int(dist.size), direction=(result.summary or {}).get("direction") or run.direction,
        )
        if grid is not None:
            an.grid_start_m, an.grid_m = grid
        else:
            an.grid_start_m, an.grid_m = (float(dist[0]) if dist.size else 0.0), 0.25
            an.arrays.append(m.ProfileArray(name="distance_m", dtype="<f8", data=arrays.encode(dist, "<f8")))
        for col in PROFILE_COLUMNS:
            if col == "distance_m":
                continue
            values = profile[col].to_numpy(float) if col in profile else np.full(dist.size, np.nan)
            an.arrays.append(m.ProfileArray(name=col, data=arrays.encode(values)))
            if grid is not None and dist.size:
                # 4 m envelope level: long-range requests read 16x less and keep the spikes.
                for stat, level in zip(("mean", "min", "max"), arrays.envelope_level(values)):
                    an.arrays.append(m.ProfileArray(name=f"{col}:{stat}{arrays.LEVEL}", data=arrays.encode(level)))
        extra_arrays, measures = reporting.analysis_extras(result, grid is not None)  # issue 12 channels
        an.arrays.extend(extra_arrays)
        db.add(an)
        db.flush()
        if measures is not None:
            measures.analysis_id = an.id
            db.add(measures)
        for sec in result.sections:
            an.sections.append(_section_row(run, sec, run.line_code if result.referenced else None))
        for e in result.exceedances:
            an.exceedances.append(m.ExceedanceRow(
                run_id=run_id, section_code=_section_of(e.peak_m, result.sections), channel=e.channel, kind=e.kind,
                level=e.level, threshold_mm=float(e.threshold_mm), start_m=float(e.start_m), end_m=float(e.end_m),
                peak_m=float(e.peak_m), peak_mm=float(e.peak_mm), length_m=float(e.length_m)))
        db.flush()
        res = db.execute(update(m.Run).where(m.Run.id == run_id, m.Run.claim_token == token).values(
            status=m.DONE, current_analysis_id=an.id, claim_token=None, stage=None, progress=1.0, error=None,
            heartbeat_at=m.utcnow()).execution_options(synchronize_session=False))
        if res.rowcount != 1:
            raise LostClaim(f"run {run_id} was taken over while its results were written")
        _supersede(db, run_id, keep_id=an.id)
        return an.id


def _supersede(db, run_id: int, keep_id: int | None) -> None:
    """Delete the results of every other analysis of the run; keep those rows as history."""
    others = select(m.Analysis.id).where(m.Analysis.run_id == run_id)
    if keep_id is not None:
        others = others.where(m.Analysis.id != keep_id)
    ids = list(db.scalars(others))
    if not ids:
        return
    for table in (m.SectionResultRow, m.ExceedanceRow, m.ProfileArray, m.AnalysisMeasures):
        db.execute(delete(table).where(table.analysis_id.in_(ids)).execution_options(synchronize_session=False))
    db.execute(update(m.Analysis).where(m.Analysis.id.in_(ids), m.Analysis.status == m.DONE)
               .values(status="superseded").execution_options(synchronize_session=False))


def write_failure(run_id: int, token: str, message: str, *, inputs_hash: str, options: Any, started_at: dt.datetime,
                  trigger: str, url: str | None = None) -> None:
    """Record a failed analysis; the run becomes ``failed`` (earlier results, if any, stay served)."""
    with session_scope(url) as db:
        db.add(m.Analysis(run_id=run_id, algorithm_version=ALGORITHM_VERSION, inputs_hash=inputs_hash,
                          parameters=repo.jsonable(options.to_dict()) if options is not None else {},
                          status=m.FAILED, trigger=trigger, worker=worker_name(), started_at=started_at,
                          finished_at=m.utcnow(), error=message))
        res = db.execute(update(m.Run).where(m.Run.id == run_id, m.Run.claim_token == token).values(
            status=m.FAILED, claim_token=None, error=message, stage=None).execution_options(synchronize_session=False))
        if res.rowcount != 1:
            raise LostClaim(f"run {run_id} was taken over")


# ---------------------------------------------------------------------------------------------- execute
def execute(run_id: int, *, trigger: str = "upload", allow_from: tuple[str, ...] = (m.QUEUED,),
            url: str | None = None) -> str:
    """Claim and analyse one run in this process. Returns ``done``, ``failed`` or ``skipped``."""
    token = claim(run_id, allow_from=allow_from, url=url)
    if token is None:
        return "skipped"
    started = m.utcnow()
    options = None
    inputs_hash = ""
    try:
        with session_scope(url) as db:
            run = db.get(m.Run, run_id)
            inputs = analysis_inputs(db, run)
            options, inputs_hash = inputs["options"], inputs["inputs_hash"]
            metadata = dict(run.metadata_json or {})
            raw_path = blobstore.path_for(run.sha256)
            line_row, ref_row = inputs["line"], inputs["reference"]
            line_obj = repo.line_object(line_row) if line_row is not None else None
            ref_obj = repo.reference_object(ref_row, line_row.code) if ref_row is not None else None
            ref_id = ref_row.id if ref_row is not None else None
            attempts = run.attempts
        if run.line_code and line_row is None:
            raise LogError(f"unknown line {run.line_code!r} in the run's metadata")
        if isinstance(options.vehicle, dict) and "__invalid__" in options.vehicle:
            raise LogError(options.vehicle["__invalid__"])
        log.info("analysing run %s (attempt %s)", run_id, attempts)
        with _Reporter(run_id, token, url) as rep:
            result = analyze_run(raw_path, metadata, line=line_obj, reference=ref_obj, options=options,
                                 progress=rep.progress, limits=get_settings().log_limits())
        analysis_id = write_results(run_id, token, result, inputs_hash=inputs_hash, options=options,
                                    reference_id=ref_id, started_at=started, trigger=trigger, url=url)
        _record_calibration(run_id, analysis_id, result.summary, options, url)
        _update_condition(run_id, trigger, url)  # the line's fused condition (issue 9), before the report uses it
        after_analysis(run_id, analysis_id, trigger=trigger, url=url, t_ready=time.monotonic())  # report, alerts
        return m.DONE
    except LostClaim as exc:
        log.warning("%s", exc)
        return "skipped"
    except (LogError, ValueError) as exc:  # a problem of the input: the run says why, and so does the log
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        log.warning("analysis of run %s failed: %s", run_id, message)
    except Exception as exc:  # a bug: keep the details in the log, a clear line in the run
        log.error("analysis of run %s crashed:\n%s", run_id, traceback.format_exc())
        message = f"internal error during analysis: {type(exc).__name__}: {exc}".splitlines()[0]
    try:
        write_failure(run_id, token, message, inputs_hash=inputs_hash, options=options, started_at=started,
                      trigger=trigger, url=url)
    except LostClaim:
        return "skipped"
    return m.FAILED


def _record_calibration(run_id: int, analysis_id: int, summary: dict, options, url: str | None) -> None:
    """Store the run's vehicle calibration for the fleet view (issue 14); never fails the analysis, whose
    results are committed already: the condition update and the report must still follow."""
    try:
        calibration_db.record_run(run_id, analysis_id, summary, options, url=url)
    except Exception:
        log.exception("recording the calibration of run %s failed", run_id)


def _update_condition(run_id: int, trigger: str, url: str | None) -> None:
    """Fold the new analysis into its line's fused condition (issue 9); never fails the analysis."""
    try:
        # a re-analysis job marks the line stale and recomputes it once at its end (nightly)
        condition.update_after_analysis(run_id, url, recompute=trigger == "upload")
    except Exception:
        log.exception("updating the fused condition after run %s failed", run_id)


def execute_in_child(run_id: int, trigger: str, allow_from: tuple[str, ...], env: dict[str, str]) -> str:
    """Entry point of an analysis child process (spawned): adopt the parent's settings, then :func:`execute`."""
    os.environ.update(env)
    reset_settings()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return execute(run_id, trigger=trigger, allow_from=allow_from)


#: Thread-pool variables of the numerical libraries (BLAS, OpenMP, numba).
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def threads_per_process(n_processes: int):
    """Share the cores between the ``n_processes`` analysis processes spawned inside the block.

    One analysis already keeps about 1.5 of 2 cores busy through BLAS and numba threads, so N
    processes that each start a thread per core oversubscribe the machine (measured on 2 cores:
    17 runs in 15.7 s with one process, 17.1 s with two; 10.0 s with two once limited). Spawned
    children read these variables when they import numpy. Variables the operator set are kept.
    """
    added = []
    if n_processes > 1:
        per_process = str(max(1, (os.cpu_count() or 1) // n_processes))
        for key in _THREAD_VARS:
            if key not in os.environ:
                os.environ[key] = per_process
                added.append(key)
    try:
        yield
    finally:
        for key in added:
            os.environ.pop(key, None)


def watch_parent(parent_pid: int, interval_s: float = 1.0) -> None:
    """Initializer of analysis child processes: exit when the parent process is gone (even after SIGKILL),
    so no orphaned analysis process outlives the service. The run's heartbeat then stops and the sweep
    hands the run to another worker."""

    def _watch() -> None:
        while True:
            time.sleep(interval_s)
            if os.getppid() != parent_pid:
                os._exit(0)

    threading.Thread(target=_watch, name="watch-parent", daemon=True).start()


def warm_up() -> None:
    """Submitted once to every fresh analysis process, so that the first upload does not wait for the
    estimator and its numba kernels to load."""
    # Local import: the web process imports this module too but never runs the estimator itself.
    from trackscope.estimation import estimator  # noqa: F401


def settings_env() -> dict[str, str]:
    """The TRACKSCOPE_* environment a child process needs to see the same database and data dir."""
    s = get_settings()
    env = {k: v for k, v in os.environ.items() if k.startswith("TRACKSCOPE_")}
    env["TRACKSCOPE_DATA_DIR"] = str(s.data_path)
    env["TRACKSCOPE_DATABASE_URL"] = s.db_url
    env["TRACKSCOPE_QUEUE_URL"] = s.queue
    return env


# ---------------------------------------------------------------------------------------------- sweep
def sweep(enqueue, url: str | None = None) -> dict[str, list[int]]:
    """Hand interrupted runs back to the queue.

    * ``running`` without heartbeat for ``stale_after_s``: back to ``queued`` (or ``failed`` after
      ``max_attempts`` interrupted attempts) and enqueued;
    * ``queued`` for longer than ``stale_after_s`` without a worker: enqueued again (the queue
      message may have been lost). Extra messages are harmless: :func:`claim` lets one through.

    ``enqueue(run_id)`` puts a run on the queue.
    """
    s = get_settings()
    now = m.utcnow()
    stale = now - dt.timedelta(seconds=s.stale_after_s)
    out: dict[str, list[int]] = {"requeued": [], "failed": [], "reenqueued": []}
    with session_scope(url) as db:
        for run in db.scalars(select(m.Run).where(m.Run.status == m.RUNNING, m.Run.heartbeat_at < stale)):
            if run.attempts >= s.max_attempts:
                res = db.execute(update(m.Run).where(m.Run.id == run.id, m.Run.claim_token == run.claim_token).values(
                    status=m.FAILED, claim_token=None, stage=None,
                    error=f"analysis interrupted {run.attempts} times (worker stopped or crashed); not retried")
                    .execution_options(synchronize_session=False))
                if res.rowcount:
                    out["failed"].append(run.id)
                continue
            res = db.execute(update(m.Run).where(m.Run.id == run.id, m.Run.claim_token == run.claim_token).values(
                status=m.QUEUED, claim_token=None, queued_at=now, stage=None, progress=0.0)
                .execution_options(synchronize_session=False))
            if res.rowcount:
                out["requeued"].append(run.id)
        for run in db.scalars(select(m.Run).where(m.Run.status == m.QUEUED, m.Run.queued_at < stale)):
            run.queued_at = now
            out["reenqueued"].append(run.id)
        # housekeeping: expired login sessions
        db.execute(delete(m.Session).where(m.Session.expires_at < now).execution_options(synchronize_session=False))
    for run_id in out["requeued"] + out["reenqueued"]:
        enqueue(run_id)
    if any(out.values()):
        log.info("sweep: %s", out)
    return out


def request_reanalysis(db, run_id: int) -> bool:
    """Mark a finished run for re-analysis (caller commits and enqueues). False if it is queued/running."""
    res = db.execute(update(m.Run).where(m.Run.id == run_id, m.Run.status.in_((m.DONE, m.FAILED))).values(
        status=m.QUEUED, queued_at=m.utcnow(), attempts=0, error=None, stage=None, progress=0.0)
        .execution_options(synchronize_session=False))
    return res.rowcount == 1
