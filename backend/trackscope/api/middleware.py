"""Cross-cutting ASGI middleware of the app, so that every route (present and future) gets it:

* :class:`SecurityHeaders` — ``X-Content-Type-Options``, ``X-Frame-Options``, a Content-Security-Policy
  the pages satisfy, ``Referrer-Policy``, cross-origin isolation headers (HSTS behind HTTPS);
* :class:`RequestGuard` — refuses at the door what no route can use and what would otherwise reach a
  parser or the database: control characters in the URL path and NUL in the query (PostgreSQL cannot
  store or compare text with NUL), and JSON bodies that are too large, nested too deeply for a recursive
  parser, or carry ``\\u0000``;
* :class:`DbRetry` — a safe (GET/HEAD) request whose database connection dropped is run once more on a
  fresh connection before the client sees ``503``.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from urllib.parse import unquote_to_bytes

import numpy as np
from starlette.types import ASGIApp, Message, Receive, Scope, Send

#: Deepest nesting of arrays/objects accepted in a JSON body (json.loads recurses per level).
MAX_JSON_DEPTH = 64
#: Header set by the database error handler on a 503 that may be retried (removed before sending).
RETRYABLE_HEADER = b"x-trackscope-retryable"

#: The Content-Security-Policy of every response. Scripts only from the app itself (no inline script,
#: no eval); inline *styles* are allowed because plotly.js and the pages set style attributes.
BASE_CSP = {
    "default-src": ["'self'"],
    "script-src": ["'self'"],
    "style-src": ["'self'", "'unsafe-inline'"],
    "img-src": ["'self'", "data:", "blob:"],
    "font-src": ["'self'", "data:"],
    "connect-src": ["'self'"],
    "worker-src": ["'self'", "blob:"],
    "object-src": ["'none'"],
    "base-uri": ["'self'"],
    "form-action": ["'self'"],
    "frame-ancestors": ["'none'"],
}
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
#: ``\u0000`` that is an escape (preceded by an even number of backslashes).
_NUL_ESCAPE = re.compile(rb'(?<!\\)(?:\\\\)*\\u0000')
_BODY_METHODS = frozenset({"POST", "PUT", "PATCH"})
_SAFE_METHODS = frozenset({"GET", "HEAD"})


def build_csp(extra: str = "", **more: list[str]) -> str:
    """The policy text: :data:`BASE_CSP`, plus ``extra`` (``"img-src https://tiles.example; ..."``, the
    sources added to each named directive) and keyword additions (``script_src=["'sha256-...'"]``)."""
    policy = {k: list(v) for k, v in BASE_CSP.items()}
    for part in extra.split(";"):
        words = part.split()
        if words:
            policy.setdefault(words[0], []).extend(w for w in words[1:] if w not in policy.get(words[0], []))
    for key, sources in more.items():
        policy.setdefault(key.replace("_", "-"), []).extend(sources)
    return "; ".join(f"{k} {' '.join(v)}" for k, v in policy.items())


def inline_script_hashes(html: str) -> list[str]:
    """CSP source expressions (``'sha256-...'``) of the inline ``<script>`` blocks of a page (for pages
    built by a library, e.g. Swagger UI, whose initialisation is inline)."""
    out = []
    for m in re.finditer(r"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", html, re.DOTALL | re.IGNORECASE):
        digest = base64.b64encode(hashlib.sha256(m.group(1).encode()).digest()).decode()
        out.append(f"'sha256-{digest}'")
    return out


class SecurityHeaders:
    """Adds the security headers to every HTTP response that does not set them itself."""

    def __init__(self, app: ASGIApp, csp: str, hsts: bool = False):
        self.app = app
        self.headers = [
            (b"x-content-type-options", b"nosniff"),
            (b"x-frame-options", b"DENY"),
            (b"content-security-policy", csp.encode()),
            (b"referrer-policy", b"same-origin"),
            (b"cross-origin-opener-policy", b"same-origin"),
            (b"cross-origin-resource-policy", b"same-origin"),
            (b"permissions-policy", b"camera=(), microphone=(), payment=(), usb=()"),
        ]
        if hsts:
            self.headers.append((b"strict-transport-security", b"max-age=31536000"))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers") or [])
                present = {k.lower() for k, _ in headers}
                headers += [(k, v) for k, v in self.headers if k not in present]
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def json_body_problem(body: bytes) -> str | None:
    """Why a JSON body is refused before parsing (too deep, NUL), or None."""
    if b"\x00" in body:
        return "the JSON body contains a NUL byte"
    if _NUL_ESCAPE.search(body):
        return "text in the request must not contain NUL characters (\\u0000)"
    skeleton = np.frombuffer(_JSON_STRING.sub(b'""', body), dtype=np.uint8)
    step = np.zeros(skeleton.size, dtype=np.int32)
    step[(skeleton == ord("[")) | (skeleton == ord("{"))] = 1
    step[(skeleton == ord("]")) | (skeleton == ord("}"))] = -1
    if step.size and int(np.cumsum(step).max(initial=0)) > MAX_JSON_DEPTH:
        return f"the JSON body is nested deeper than {MAX_JSON_DEPTH} levels"
    return None


class RequestGuard:
    """Refuses URLs with control characters / NUL and unusable JSON bodies (see the module docstring)."""

    def __init__(self, app: ASGIApp, max_json_bytes: int):
        self.app = app
        self.max_json_bytes = max_json_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        if any(ord(c) < 0x20 or ord(c) == 0x7F for c in path):
            await _answer(send, 400, "the URL path contains a control character (e.g. %00)")
            return
        query = scope.get("query_string") or b""
        if b"%00" in query or b"\x00" in unquote_to_bytes(query):
            await _answer(send, 400, "the query string contains a NUL character (%00)")
            return
        if scope["method"] in _BODY_METHODS and _is_json(scope):
            buf = bytearray()
            more = True
            while more:
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
                buf += message.get("body", b"")
                more = message.get("more_body", False)
                if len(buf) > self.max_json_bytes:
                    await _answer(send, 413, f"JSON body larger than {self.max_json_bytes // 1024} KiB")
                    return
            body = bytes(buf)
            problem = json_body_problem(body)
            if problem:
                await _answer(send, 422, problem)
                return
            receive = _replay(body, receive)
        await self.app(scope, receive, send)


def _is_json(scope: Scope) -> bool:
    for key, value in scope.get("headers") or ():
        if key == b"content-type":
            ctype = value.split(b";", 1)[0].strip().lower()
            return ctype == b"application/json" or ctype.endswith(b"+json")
    return False


def _replay(body: bytes, receive: Receive) -> Receive:
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


class DbRetry:
    """Runs a GET/HEAD request once more when its answer is a retryable database 503 (connection lost).

    The error handler marks such answers with :data:`RETRYABLE_HEADER`; nothing of the first answer
    reaches the client when the request is retried. The marker is always removed.
    """

    def __init__(self, app: ASGIApp):
        self.app = app
        self.retried = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in _SAFE_METHODS:
            await self.app(scope, receive, _strip_marker(send))
            return
        swallowed = False

        async def first_send(message: Message) -> None:
            nonlocal swallowed
            if message["type"] == "http.response.start" and any(
                    k == RETRYABLE_HEADER for k, _ in message.get("headers") or ()):
                swallowed = True
            if not swallowed:
                await send(message)

        await self.app(scope, receive, first_send)
        if swallowed:
            self.retried += 1
            await self.app(scope, receive, _strip_marker(send))


def _strip_marker(send: Send) -> Send:
    async def strip(message: Message) -> None:
        if message["type"] == "http.response.start":
            message = {**message, "headers": [(k, v) for k, v in message.get("headers") or ()
                                              if k != RETRYABLE_HEADER]}
        await send(message)

    return strip


async def _answer(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})
