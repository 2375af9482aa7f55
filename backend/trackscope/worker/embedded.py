"""Huey consumer and sweeper threads inside a running process (``serve``) or as the main loop (``worker``)."""

from __future__ import annotations

import logging
import threading

from huey.consumer import Consumer

from trackscope.config import get_settings
from trackscope.worker import jobs, queue

log = logging.getLogger("trackscope.worker")


class _QuietConsumer(Consumer):
    """A consumer that can run in a non-main thread: the host process owns the signal handlers."""

    def _set_signal_handlers(self):
        pass


class Sweeper(threading.Thread):
    """Calls :func:`trackscope.worker.jobs.sweep` every ``sweep_interval_s`` seconds."""

    def __init__(self):
        super().__init__(name="trackscope-sweeper", daemon=True)
        self.stop_event = threading.Event()

    def run(self) -> None:
        interval = get_settings().sweep_interval_s
        while True:
            try:
                jobs.sweep(queue.enqueue)
            except Exception as exc:  # database away: try again next time
                log.warning("sweep failed: %s", exc)
            if self.stop_event.wait(interval):
                return


class EmbeddedWorker:
    """The worker of ``trackscope serve``: Huey thread workers + analyses in child processes + sweeper."""

    def __init__(self, workers: int | None = None, periodic: bool = True, subprocess: bool = True):
        n = workers or get_settings().analysis_processes
        if subprocess:
            queue.use_process_pool(n)
        self.consumer = _QuietConsumer(queue.get_queue().huey, workers=n, periodic=periodic, worker_type="thread",
                                       check_worker_health=True)
        self.sweeper = Sweeper()

    def start(self) -> None:
        self.consumer.start()
        self.sweeper.start()
        log.info("embedded worker started")

    def stop(self) -> None:
        self.sweeper.stop_event.set()
        self.consumer.stop(graceful=False)
        queue.shutdown_pool()
