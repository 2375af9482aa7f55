"""Alerts: urgent exceedances and section-condition crossings sent by webhook and/or e-mail
(:mod:`.engine`). No database here: the service supplies a store of its own."""

from .engine import (
    AlertConfig,
    AlertConfigError,
    AlertEvent,
    AlertRecord,
    AlertStore,
    JsonFileStore,
    MemoryStore,
    SmtpSettings,
    dispatch,
    events_from_report,
    webhook_payload,
)

__all__ = ["AlertConfig", "AlertConfigError", "AlertEvent", "AlertRecord", "AlertStore", "JsonFileStore",
           "MemoryStore", "SmtpSettings", "dispatch", "events_from_report", "webhook_payload"]
