"""``trackscope serve``: migrate, set up the first admin and the demo data, run the web app with the embedded worker."""

from __future__ import annotations

import argparse
import logging
import sys
import threading

import uvicorn

from trackscope.api.app import create_app
from trackscope.auth.accounts import bootstrap_admin
from trackscope.commands.service_options import add_location_options, open_service
from trackscope.db.demo import load_demo
from trackscope.worker import queue
from trackscope.worker.embedded import EmbeddedWorker


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("serve", help="run the web service (migrates the database, embedded worker)",
                              description=__doc__)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    add_location_options(p)
    p.add_argument("--no-demo", action="store_true", help="do not load the demo data (sample_runs)")
    p.add_argument("--no-worker", action="store_true",
                   help="do not run the embedded worker (stand-alone `trackscope worker` processes do the work)")
    p.add_argument("--workers", type=int, default=None,
                   help="analyses run in parallel by the embedded worker (TRACKSCOPE_ANALYSIS_PROCESSES, default 1)")
    p.add_argument("--log-level", default="info")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)
    settings = open_service(args, create=True)
    if settings is None:
        return 1
    first = bootstrap_admin()
    if first:
        print("First start: created the administrator account and an API key (shown only now):", flush=True)
        print(f"  username: {first['username']}", flush=True)
        print(f"  password: {first['password']}", flush=True)
        print(f"  API key:  {first['api_key']}", flush=True)
    worker = None
    if not args.no_worker:
        worker = EmbeddedWorker(workers=args.workers)
        worker.start()
    if not args.no_demo:
        # In the background: the service answers at once while the demo line, reference and runs are stored.
        def _demo() -> None:
            added = load_demo(enqueue=queue.enqueue)
            if any(added.values()):
                print(f"Demo data loaded: {added['lines']} line(s), {added['references']} reference(s), "
                      f"{added['runs']} run(s)", flush=True)
            else:
                print("Demo data: nothing new to load", flush=True)

        threading.Thread(target=_demo, name="demo-loader", daemon=True).start()

    # The loop thread answers health checks and sheds the excess: it gets the GIL from a busy worker thread
    # after this long (Python's default is 5 ms; docs/service.md, "Under load").
    sys.setswitchinterval(settings.switch_interval_ms / 1000)
    app = create_app()
    where = "configured database" if settings.database_url else f"SQLite in {settings.data_path}"
    print(f"TrackScope at http://{args.host}:{args.port}/ ({where}); API docs at /api/docs", flush=True)
    try:
        uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level.lower(),
                    timeout_keep_alive=settings.keep_alive_s)
    finally:
        if worker is not None:
            worker.stop()
    return 0
