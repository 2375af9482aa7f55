"""Local alert receivers for the tests: a webhook HTTP server and an SMTP server (aiosmtpd)."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from aiosmtpd.controller import Controller


class WebhookReceiver:
    """Local webhook receiver; the first ``fail_first`` requests get HTTP 500."""

    def __init__(self, fail_first: int = 0):
        self.bodies: list[dict] = []
        self.times: list[float] = []  # time.monotonic() of each accepted request (same process)
        self.wall_times: list[float] = []  # time.time() (to compare with another process' timestamps)
        self.fail_left = fail_first
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 - http.server API
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                if owner.fail_left > 0:
                    owner.fail_left -= 1
                    self.send_response(500)
                    self.end_headers()
                    return
                owner.bodies.append(body)
                owner.times.append(time.monotonic())
                owner.wall_times.append(time.time())
                self.send_response(200)
                self.end_headers()
                self.wfile.write(b"ok")

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()


class Mailbox:
    """aiosmtpd handler keeping ``(recipients, message text)`` and the ``time.time()`` of each message."""

    def __init__(self):
        self.messages = []
        self.wall_times: list[float] = []

    async def handle_DATA(self, server, session, envelope):  # noqa: N802 - aiosmtpd API
        self.messages.append((envelope.rcpt_tos, envelope.content.decode("utf-8", "replace")))
        self.wall_times.append(time.time())
        return "250 OK"


@contextlib.contextmanager
def local_smtp():
    """An aiosmtpd server on a free localhost port: yields ``(mailbox, port)``."""
    box = Mailbox()
    with socket.socket() as s:  # a free port: aiosmtpd's start-up check cannot use port 0
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctl = Controller(box, hostname="127.0.0.1", port=port)
    ctl.start()
    try:
        yield box, port
    finally:
        ctl.stop()
