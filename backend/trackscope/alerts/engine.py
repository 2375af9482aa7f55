"""Alert engine: urgent exceedances and section-condition crossings -> webhook and/or e-mail.

Flow: :func:`events_from_report` picks from a report's exception list the rows at the levels the
line's :class:`AlertConfig` calls urgent (default: each table's most severe level), plus sections
whose condition rose to or past a configured level since the last analysis; :func:`dispatch` drops
events already alerted at the same level within ``dedup_m`` of the same place (the
:class:`AlertStore` remembers), sends the rest to every configured target with retries and
exponential back-off, and records each attempt's outcome (``sent`` / ``failed``).

Webhook body: ``{"text": "...", "trackscope": {...structured fields...}}``. ``text`` is what Slack,
Mattermost and Microsoft Teams incoming webhooks display; chat services ignore the extra key, and
other receivers read the structured fields. E-mail goes through SMTP (stdlib ``smtplib``), optionally
STARTTLS and login.
"""

from __future__ import annotations

import datetime as dt
import json
import smtplib
import threading
import time
import urllib.error
import urllib.request
from dataclasses import asdict, dataclass, field
from email.message import EmailMessage
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol

__all__ = [
    "AlertConfig",
    "AlertConfigError",
    "AlertEvent",
    "AlertRecord",
    "AlertStore",
    "JsonFileStore",
    "MemoryStore",
    "SmtpSettings",
    "dispatch",
    "events_from_report",
    "webhook_payload",
]


class AlertConfigError(ValueError):
    """An invalid alert configuration (one-line message)."""


@dataclass
class SmtpSettings:
    """Outgoing mail server. ``port`` 25/587 with ``starttls``; credentials optional."""

    host: str
    port: int = 25
    sender: str = "trackscope@localhost"
    starttls: bool = False
    username: str | None = None
    password: str | None = None
    timeout_s: float = 10.0


@dataclass
class AlertConfig:
    """Alerting of one line, set by an admin.

    Attributes
    ----------
    enabled : bool
    webhook_urls : list of str
        http(s) URLs of incoming webhooks.
    email_to : list of str
        Recipients (needs SMTP settings at dispatch).
    urgent_levels : list of str or None
        Level names that alert; None = the most severe level of the tolerance table and of the ride
        thresholds.
    section_levels : list of str
        A section whose worst level rises to one of these (from a lower one) alerts; empty = never.
    dedup_m : float
        Same line, channel, measure and level within this distance of an alerted one: not alerted again.
    max_attempts : int
        Tries per target (1 = no retry).
    backoff_s : float
        Wait before the 2nd try; doubles each time.
    timeout_s : float
        Per webhook request.
    """

    enabled: bool = True
    webhook_urls: list[str] = field(default_factory=list)
    email_to: list[str] = field(default_factory=list)
    urgent_levels: list[str] | None = None
    section_levels: list[str] = field(default_factory=list)
    dedup_m: float = 20.0
    max_attempts: int = 4
    backoff_s: float = 1.0
    timeout_s: float = 5.0

    def __post_init__(self):
        for u in self.webhook_urls:
            if not isinstance(u, str) or not u.startswith(("http://", "https://")):
                raise AlertConfigError(f"webhook URL {u!r} must start with http:// or https://")
        for a in self.email_to:
            if not isinstance(a, str) or "@" not in a or any(c in a for c in " \r\n,;"):
                raise AlertConfigError(f"e-mail address {a!r} is not one address")
        if not (1 <= int(self.max_attempts) <= 10):
            raise AlertConfigError("max_attempts must be 1-10")
        if not (0 <= float(self.backoff_s) <= 600 and 0 < float(self.timeout_s) <= 60 and 0 <= float(self.dedup_m) <= 10000):
            raise AlertConfigError("backoff_s 0-600, timeout_s 0-60 and dedup_m 0-10000 are required")
        if self.urgent_levels is not None and not all(isinstance(x, str) and x for x in self.urgent_levels):
            raise AlertConfigError("urgent_levels must be level names")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AlertConfig:
        if not isinstance(d, dict):
            raise AlertConfigError("alert configuration must be an object")
        unknown = set(d) - {f for f in cls.__dataclass_fields__}
        if unknown:
            raise AlertConfigError(f"alert configuration: unknown keys {sorted(unknown)}")
        try:
            return cls(**d)
        except TypeError as exc:
            raise AlertConfigError(f"alert configuration: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class AlertEvent:
    """Something to alert about.

    Attributes
    ----------
    kind : {"exceedance", "section_condition"}
    line_code, channel, measure, level : str
    location_m : float
        Chainage (peak of the exceedance, or the section start).
    text : str
        The human message.
    fields : dict
        Structured data (location km+m, lat/lon, value, limit, unit, section, run, ...).
    """

    kind: str
    line_code: str
    channel: str
    measure: str
    level: str
    location_m: float
    text: str
    fields: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class AlertRecord:
    """Outcome of sending one event to one target."""

    event: dict[str, Any]
    target: str
    status: str  # "sent" | "failed"
    attempts: int
    error: str = ""
    at: str = ""
    latency_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class AlertStore(Protocol):
    """Remembers what was alerted (deduplication) and every attempt's outcome."""

    def already_alerted(self, event: AlertEvent, dedup_m: float) -> bool: ...

    def add(self, record: AlertRecord) -> None: ...


class MemoryStore:
    """In-process store (tests, one-shot CLI runs)."""

    def __init__(self) -> None:
        self.records: list[AlertRecord] = []
        self._lock = threading.Lock()

    def already_alerted(self, event: AlertEvent, dedup_m: float) -> bool:
        with self._lock:
            return any(_same(r.event, event, dedup_m) for r in self.records if r.status == "sent")

    def add(self, record: AlertRecord) -> None:
        with self._lock:
            self.records.append(record)


class JsonFileStore(MemoryStore):
    """A :class:`MemoryStore` kept in a JSON file (the CLI's state between runs)."""

    def __init__(self, path: str | Path) -> None:
        super().__init__()
        self.path = Path(path)
        if self.path.is_file():
            rows = json.loads(self.path.read_text(encoding="utf-8"))
            self.records = [AlertRecord(**r) for r in rows]

    def add(self, record: AlertRecord) -> None:
        super().add(record)
        self.path.write_text(json.dumps([r.to_dict() for r in self.records], indent=1), encoding="utf-8")


def _same(stored: dict[str, Any], event: AlertEvent, dedup_m: float) -> bool:
    return (stored["kind"] == event.kind and stored["line_code"] == event.line_code
            and stored["channel"] == event.channel and stored["measure"] == event.measure
            and stored["level"] == event.level and abs(float(stored["location_m"]) - event.location_m) <= dedup_m)


def events_from_report(data, config: AlertConfig, *, section_levels: dict[str, str] | None = None,
                       previous_section_levels: dict[str, str | None] | None = None) -> list[AlertEvent]:
    """Events of one report: urgent exceptions and section-condition crossings.

    Parameters
    ----------
    data : trackscope.reports.ReportData
    config : AlertConfig
    section_levels : dict, optional
        Section code -> worst level of this analysis (None = none exceeded).
    previous_section_levels : dict, optional
        The same before this analysis (stored condition).

    Returns
    -------
    list of AlertEvent
    """
    if not config.enabled:
        return []
    order = list((data.tolerance or {}).get("level_order") or [])
    out = []
    for e in data.exceptions:
        urgent = e.level in config.urgent_levels if config.urgent_levels is not None else e.urgent
        if not urgent:
            continue
        where = f"{e.location} ({e.nearest_station})" if e.nearest_station else e.location
        text = (f"TrackScope {data.line_code}: {e.level.upper()} {e.channel} {e.measure} {e.peak_value:+.2f} {e.unit} "
                f"(limit {e.threshold:.2f}) at km {where}, {e.length_m:.1f} m long"
                + (f", {e.speed_kmh:.0f} km/h" if e.speed_kmh is not None else "")
                + (f" - {data.date}" if data.date else "")
                + (" [ILLUSTRATIVE limits]" if data.illustrative else ""))
        out.append(AlertEvent("exceedance", data.line_code, e.channel, e.measure, e.level, e.peak_m, text, {
            "location": e.location, "chainage_m": e.peak_m, "start_m": e.start_m, "end_m": e.end_m,
            "lat_deg": e.lat_deg, "lon_deg": e.lon_deg, "nearest_station": e.nearest_station, "section": e.section,
            "value": e.peak_value, "limit": e.threshold, "unit": e.unit, "speed_kmh": e.speed_kmh,
            "confidence": e.confidence, "date": data.date, "run": (data.meta or {}).get("run_id"),
            "direction": data.direction, "illustrative": data.illustrative}))
    if config.section_levels and section_levels:
        prev = previous_section_levels or {}
        for code, level in section_levels.items():
            if level not in config.section_levels:
                continue
            before = prev.get(code)
            rank = order.index(level) if level in order else -1
            rank_before = order.index(before) if before in order else -1
            if rank <= rank_before:
                continue
            start = next((s["chainage_m"] for s in data.stations if s["code"] == code.split("-")[0]), 0.0)
            text = (f"TrackScope {data.line_code}: section {code} condition rose to {level.upper()}"
                    f" (was {before or 'below all levels'})" + (f" - {data.date}" if data.date else ""))
            out.append(AlertEvent("section_condition", data.line_code, "", "section", level, float(start), text,
                                  {"section": code, "level": level, "previous_level": before, "date": data.date}))
    return out


def webhook_payload(event: AlertEvent) -> dict[str, Any]:
    """Chat-compatible JSON body: ``text`` + structured ``trackscope`` fields."""
    return {"text": event.text, "trackscope": {k: v for k, v in event.to_dict().items() if k != "text"}}


def _post_json(url: str, body: dict[str, Any], timeout_s: float) -> None:
    req = urllib.request.Request(url, data=json.dumps(body).encode("utf-8"), method="POST",
                                 headers={"Content-Type": "application/json", "User-Agent": "TrackScope-alerts"})
    with urllib.request.urlopen(req, timeout=timeout_s) as resp:  # noqa: S310 - admin-configured http(s) URL
        if not 200 <= resp.status < 300:
            raise urllib.error.HTTPError(url, resp.status, "unexpected status", resp.headers, None)


def _send_mail(smtp: SmtpSettings, to: str, event: AlertEvent) -> None:
    msg = EmailMessage()
    msg["From"] = smtp.sender
    msg["To"] = to
    msg["Subject"] = f"[TrackScope {event.line_code}] {event.level.upper()} {event.measure} at {event.fields.get('location', '')}".strip()
    msg.set_content(event.text + "\n\n" + json.dumps(event.fields, indent=1, default=str))
    with smtplib.SMTP(smtp.host, smtp.port, timeout=smtp.timeout_s) as s:
        if smtp.starttls:
            s.starttls()
        if smtp.username:
            s.login(smtp.username, smtp.password or "")
        s.send_message(msg)


def _no_smtp() -> None:
    raise ValueError("no SMTP server configured")


def _with_retries(fn: Callable[[], None], config: AlertConfig, sleep: Callable[[float], None]) -> tuple[int, str]:
    error = ""
    for attempt in range(1, int(config.max_attempts) + 1):
        try:
            fn()
            return attempt, ""
        except (OSError, smtplib.SMTPException, ValueError) as exc:  # URLError/HTTPError/timeouts are OSError
            error = f"{type(exc).__name__}: {exc}"
            if attempt < config.max_attempts:
                sleep(float(config.backoff_s) * 2 ** (attempt - 1))
    return int(config.max_attempts), error


def dispatch(events: Iterable[AlertEvent], config: AlertConfig, store: AlertStore, *, smtp: SmtpSettings | None = None,
             sleep: Callable[[float], None] = time.sleep, t_ready: float | None = None) -> list[AlertRecord]:
    """Send new events to every target, with retries; record each outcome.

    Parameters
    ----------
    events : iterable of AlertEvent
    config : AlertConfig
    store : AlertStore
        Deduplication memory and record sink.
    smtp : SmtpSettings, optional
        Needed when ``config.email_to`` is set (otherwise each e-mail target is recorded as failed).
    sleep : callable
        Back-off wait (tests pass a fast one).
    t_ready : float, optional
        ``time.monotonic()`` when the analysis finished: each record's ``latency_s`` is measured from it.

    Returns
    -------
    list of AlertRecord
        One per (new event, target); events already alerted are skipped.
    """
    out = []
    for ev in events:
        if store.already_alerted(ev, config.dedup_m):
            continue
        targets: list[tuple[str, Callable[[], None]]] = [
            (url, lambda url=url: _post_json(url, webhook_payload(ev), config.timeout_s)) for url in config.webhook_urls]
        for to in config.email_to:
            if smtp is None:
                targets.append((f"mailto:{to}", _no_smtp))
            else:
                targets.append((f"mailto:{to}", lambda to=to: _send_mail(smtp, to, ev)))
        for name, fn in targets:
            attempts, error = _with_retries(fn, config, sleep)
            rec = AlertRecord(event=ev.to_dict(), target=name, status="failed" if error else "sent", attempts=attempts,
                              error=error, at=dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
                              latency_s=None if t_ready is None else round(time.monotonic() - t_ready, 3))
            store.add(rec)
            out.append(rec)
    return out
