"""Admission control: a web process serves a bounded number of requests at once and sheds the excess fast.

Every HTTP request is put in a *lane* by its path (:func:`lane_of`): ``api`` (the REST API and pages),
``health``, ``control`` (admin and session routes), ``login`` (password hashing), ``upload`` (multipart
bodies) and ``static``. A lane serves ``limit`` requests at once; up to ``queue`` more wait (in the event
loop, holding no thread and no database connection) for at most ``wait_s``. A request that finds the
queue full, or waits longer, gets ``503`` with ``Retry-After`` at once. Because the lanes are separate,
health checks and administrators get in while the API is saturated, and a burst of uploads cannot take
the slots of the readers.

The threadpool and the database pool are sized from the same lane limits
(:attr:`trackscope.config.Settings.web_threads`, :attr:`~trackscope.config.Settings.db_pool_size`), so an
admitted request always finds a thread and a connection: throughput stays at its peak beyond capacity
instead of collapsing into pool time-outs.

One client (an API key, a login session, else a client address) may have at most
:attr:`~trackscope.config.Settings.per_client_concurrency` requests in flight (served or waiting) in the
lanes other than ``health`` and ``static``; more get ``429`` with ``Retry-After``, so one client cannot
starve the others. The limits are per web process (several processes multiply them).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import time
from collections import deque
from dataclasses import dataclass, field

from starlette.requests import cookie_parser
from starlette.types import ASGIApp, Receive, Scope, Send

from trackscope.config import Settings, get_settings

#: Lanes whose requests are not counted per client (anonymous and cheap).
UNCOUNTED_LANES = frozenset({"health", "static"})
SESSION_COOKIE = "ts_session"
_STATIC_PREFIXES = ("/static/", "/api/docs/assets/")
_UPLOAD_METHODS = frozenset({"POST", "PUT", "PATCH"})


def lane_of(scope: Scope) -> str:
    """The lane of an HTTP request (see the module docstring)."""
    path: str = scope["path"]
    method: str = scope["method"]
    if path == "/api/v1/health":
        return "health"
    if path.startswith(_STATIC_PREFIXES) or path == "/login":
        return "static"
    if path == "/api/v1/auth/login":
        return "login"
    if path.startswith(("/api/v1/admin/", "/api/v1/auth/")):
        return "control"
    if method in _UPLOAD_METHODS and _header(scope, b"content-type").lower().startswith("multipart/"):
        return "upload"
    return "api"


def _header(scope: Scope, name: bytes) -> str:
    for key, value in scope.get("headers") or ():
        if key == name:
            return value.decode("latin-1")
    return ""


def client_key(scope: Scope) -> str:
    """Who is asking: the API key, else the session cookie (both hashed), else the client address."""
    key = _header(scope, b"x-api-key").strip()
    if key:
        return "key:" + hashlib.sha256(key.encode()).hexdigest()[:24]
    cookies = _header(scope, b"cookie")
    if cookies:
        token = cookie_parser(cookies).get(SESSION_COOKIE)
        if token:
            return "session:" + hashlib.sha256(token.encode()).hexdigest()[:24]
    client = scope.get("client")
    return "addr:" + (client[0] if client else "unknown")


@dataclass
class Lane:
    """A bounded set of slots with a bounded FIFO queue (see the module docstring)."""

    name: str
    limit: int
    queue: int
    wait_s: float
    active: int = 0
    waiters: deque = field(default_factory=deque)
    #: Exponentially weighted mean time a request holds a slot, s (for Retry-After).
    service_s: float = 0.05
    served: int = 0
    shed: int = 0
    #: Recent (finished at, seconds from arrival to answer, shed?) of this lane, for :meth:`latency_ms`.
    recent: deque = field(default_factory=lambda: deque(maxlen=20_000))

    def latency_ms(self, window_s: float, shed: bool, q: float) -> float | None:
        """Quantile ``q`` of the server-side time from arrival to answer over the last ``window_s``, ms."""
        since = time.monotonic() - window_s
        values = sorted(d for t, d, s in self.recent if t >= since and s == shed)
        return round(values[min(len(values) - 1, int(q * len(values)))] * 1000, 1) if values else None

    async def acquire(self) -> bool:
        """Take a slot, waiting in the queue when all are busy. False: queue full or waited ``wait_s``."""
        if self.active < self.limit and not self.waiters:
            self.active += 1
            return True
        # Shed at once what could not be served within wait_s anyway (the queue is full, or the time to
        # serve what waits already passes the longest wait): a fast 503, not a 503 after waiting.
        expected_s = (len(self.waiters) + 1) * self.service_s / self.limit
        if len(self.waiters) >= self.queue or expected_s > self.wait_s:
            self.shed += 1
            return False
        fut = asyncio.get_running_loop().create_future()
        self.waiters.append(fut)
        try:
            await asyncio.wait({fut}, timeout=self.wait_s)
        except asyncio.CancelledError:
            self._abandon(fut)
            raise
        if fut.done() and not fut.cancelled():
            return True  # the slot was handed over by release()
        self._abandon(fut)
        self.shed += 1
        return False

    def _abandon(self, fut: asyncio.Future) -> None:
        if fut.done() and not fut.cancelled():
            self.release(0.0)  # granted at the last moment: pass the slot on
            return
        fut.cancel()
        try:
            self.waiters.remove(fut)
        except ValueError:
            pass

    def release(self, held_s: float) -> None:
        """Give a slot back (to the first waiter, if any)."""
        if held_s > 0:
            self.service_s += 0.1 * (held_s - self.service_s)
            self.served += 1
        while self.waiters:
            fut = self.waiters.popleft()
            if not fut.done():
                fut.set_result(None)
                return
        self.active -= 1

    def retry_after_s(self) -> int:
        """Seconds after which a retry may find room: the time to serve what is queued, 1..60."""
        backlog = len(self.waiters) + self.active
        return int(min(60, max(1, math.ceil(self.service_s * backlog / max(1, self.limit)))))


class Admission:
    """The lanes and per-client counts of one web process (shared by the middleware and its statistics)."""

    def __init__(self, settings: Settings | None = None):
        s = settings or get_settings()
        self.lanes = {name: Lane(name, limit, queue, wait_s) for name, (limit, queue, wait_s) in s.lanes.items()}
        self.per_client = s.per_client_concurrency
        self.in_flight: dict[str, int] = {}
        self.too_many = 0

    def stats(self, window_s: float = 60.0) -> dict[str, dict]:
        """Per lane: served at once, waiting, served in all, shed (503), and the server-side time from
        arrival to answer (p50/p99 over the last ``window_s``) of served and of shed requests; and the
        clients' 429 count."""
        out = {name: {"active": ln.active, "waiting": len(ln.waiters), "served": ln.served, "shed": ln.shed,
                      "served_p50_ms": ln.latency_ms(window_s, False, 0.5),
                      "served_p99_ms": ln.latency_ms(window_s, False, 0.99),
                      "shed_p50_ms": ln.latency_ms(window_s, True, 0.5),
                      "shed_p99_ms": ln.latency_ms(window_s, True, 0.99)}
               for name, ln in self.lanes.items()}
        out["clients"] = {"in_flight": sum(self.in_flight.values()), "refused_429": self.too_many}
        return out


class AdmissionControl:
    """ASGI middleware applying the lanes and the per-client limit of an :class:`Admission`."""

    def __init__(self, app: ASGIApp, admission: Admission):
        self.app = app
        self.admission = admission

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        adm = self.admission
        lane = adm.lanes[lane_of(scope)]
        arrived = time.monotonic()
        who = None if lane.name in UNCOUNTED_LANES else client_key(scope)
        if who is not None:
            n = adm.in_flight.get(who, 0)
            if n >= adm.per_client:
                adm.too_many += 1
                await _refuse(send, 429, f"too many requests in flight from this client (at most {adm.per_client} "
                                         "at once); wait for the answers before sending more", 1)
                return
            adm.in_flight[who] = n + 1
        try:
            if not await lane.acquire():
                await _refuse(send, 503, f"the server is busy ({lane.name}: {lane.active} requests in progress, "
                                         f"{len(lane.waiters)} waiting); retry later", lane.retry_after_s())
                now = time.monotonic()
                lane.recent.append((now, now - arrived, True))
                return
            t0 = time.monotonic()
            try:
                await self.app(scope, receive, send)
            finally:
                now = time.monotonic()
                lane.release(now - t0)
                lane.recent.append((now, now - arrived, False))
        finally:
            if who is not None:
                left = adm.in_flight[who] - 1
                if left:
                    adm.in_flight[who] = left
                else:
                    del adm.in_flight[who]


async def _refuse(send: Send, status: int, detail: str, retry_after_s: int) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"retry-after", str(retry_after_s).encode()), (b"cache-control", b"no-store")]})
    await send({"type": "http.response.body", "body": body})
