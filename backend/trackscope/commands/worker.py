"""``trackscope worker``: a stand-alone analysis worker (Huey consumer) for scale-out deployments."""

from __future__ import annotations

import argparse
import logging

from huey.consumer import Consumer

from trackscope.commands.service_options import add_location_options, open_service
from trackscope.worker import queue
from trackscope.worker.embedded import Sweeper


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("worker", help="run a stand-alone analysis worker (PostgreSQL + Redis deployments)",
                              description=__doc__)
    p.add_argument("--workers", type=int, default=1, help="analyses in parallel in this process (default 1)")
    p.add_argument("--worker-type", choices=("thread", "process"), default="thread",
                   help="Huey worker type; analyses are CPU-bound, so use process for --workers > 1")
    p.add_argument("--no-periodic", action="store_true", help="do not schedule the nightly job from this worker")
    add_location_options(p)
    p.add_argument("--log-level", default="info")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    if open_service(args) is None:
        return 1
    sweeper = Sweeper()

    class _Consumer(Consumer):
        def start(self):
            super().start()  # forks the process workers first: no thread of ours may exist at fork time
            sweeper.start()

    consumer = _Consumer(queue.get_queue().huey, workers=max(1, args.workers), periodic=not args.no_periodic,
                         worker_type=args.worker_type)
    consumer.run()
    sweeper.stop_event.set()
    return 0
