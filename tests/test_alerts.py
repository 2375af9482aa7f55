"""Alerts against a local HTTP receiver and a local SMTP server (aiosmtpd) started by the test."""

from __future__ import annotations

import json
import time

import pytest
from alert_receivers import WebhookReceiver, local_smtp

from trackscope.alerts import (
    AlertConfig,
    AlertConfigError,
    JsonFileStore,
    MemoryStore,
    SmtpSettings,
    dispatch,
    events_from_report,
)
from trackscope.bench.report import synthetic_condition
from trackscope.reports import report_from_profile


@pytest.fixture()
def receiver():
    r = WebhookReceiver()
    yield r
    r.close()


@pytest.fixture(scope="module")
def smtp_server():
    with local_smtp() as (box, port):
        yield box, SmtpSettings(host="127.0.0.1", port=port, sender="ts@example.org")


@pytest.fixture(scope="module")
def report():
    line, profile = synthetic_condition(length_km=3.0, n_exceptions=6, seed=2)
    data = report_from_profile(profile, line=line, period="2026-12-01")
    # make two exceptions urgent (the table's most severe level) so there is something to alert
    urgent = [e for e in data.exceptions][:2]
    for e in urgent:
        e.level, e.urgent = "urgent", True
    return data


def _no_wait(_s):
    return None


def test_urgent_exceedances_reach_webhook_and_mailbox(report, receiver, smtp_server):
    box, smtp = smtp_server
    cfg = AlertConfig(webhook_urls=[receiver.url], email_to=["pway@example.org"])
    events = events_from_report(report, cfg)
    assert len(events) == 2 and all(ev.level == "urgent" for ev in events)
    t_ready = time.monotonic()
    records = dispatch(events, cfg, MemoryStore(), smtp=smtp, t_ready=t_ready)
    assert [r.status for r in records] == ["sent"] * 4
    assert len(receiver.bodies) == 2
    body = receiver.bodies[0]
    assert body["text"].startswith("TrackScope BENCH: URGENT") and "km " in body["text"]
    f = body["trackscope"]["fields"]
    assert f["location"] == report.exceptions[0].location and f["lat_deg"] == pytest.approx(report.exceptions[0].lat_deg)
    assert f["illustrative"] is True and "[ILLUSTRATIVE limits]" in body["text"]
    assert max(receiver.times) - t_ready < 10.0
    assert len(box.messages) == 2 and box.messages[0][0] == ["pway@example.org"]
    assert "URGENT" in box.messages[0][1] and report.exceptions[0].location in box.messages[0][1]


def test_deduplicated_per_location_and_level(report, receiver, tmp_path):
    cfg = AlertConfig(webhook_urls=[receiver.url])
    store = JsonFileStore(tmp_path / "alerts.json")
    assert len(dispatch(events_from_report(report, cfg), cfg, store)) == 2
    # the same report again (e.g. re-analysis): nothing new, also after reloading the store from disk
    again = JsonFileStore(tmp_path / "alerts.json")
    assert dispatch(events_from_report(report, cfg), cfg, again) == []
    assert len(receiver.bodies) == 2
    # a few metres away (next run's placement), same level: still the same defect
    moved = events_from_report(report, cfg)
    for ev in moved:
        ev.location_m += 12.0
    assert dispatch(moved, cfg, again) == []
    # a higher level at the same place is new
    ev = events_from_report(report, cfg)[0]
    ev.level = "closure"
    assert [r.status for r in dispatch([ev], cfg, again)] == ["sent"]


def test_retried_with_backoff_then_recorded(report):
    flaky = WebhookReceiver(fail_first=2)
    try:
        waits = []
        cfg = AlertConfig(webhook_urls=[flaky.url], max_attempts=4, backoff_s=0.5)
        rec = dispatch(events_from_report(report, cfg)[:1], cfg, MemoryStore(), sleep=waits.append)
        assert rec[0].status == "sent" and rec[0].attempts == 3 and waits == [0.5, 1.0]
        dead = AlertConfig(webhook_urls=["http://127.0.0.1:9/none"], max_attempts=3, backoff_s=0.1)
        store = MemoryStore()
        rec = dispatch(events_from_report(report, dead)[:1], dead, store, sleep=_no_wait)
        assert rec[0].status == "failed" and rec[0].attempts == 3 and rec[0].error
        # a failed alert is not a sent one: the next analysis tries again
        assert len(dispatch(events_from_report(report, dead)[:1], dead, store, sleep=_no_wait)) == 1
        nomail = AlertConfig(email_to=["a@example.org"], max_attempts=1)
        assert dispatch(events_from_report(report, nomail)[:1], nomail, MemoryStore())[0].error.endswith(
            "no SMTP server configured")
    finally:
        flaky.close()


def test_section_condition_crossing(report):
    cfg = AlertConfig(section_levels=["maintenance", "urgent"], urgent_levels=[])
    ev = events_from_report(report, cfg, section_levels={"S1-S2": "maintenance", "S2-S3": "target"},
                            previous_section_levels={"S1-S2": "target", "S2-S3": None})
    assert [(e.kind, e.fields["section"], e.level) for e in ev] == [("section_condition", "S1-S2", "maintenance")]
    # no crossing when it was already there
    assert events_from_report(report, cfg, section_levels={"S1-S2": "maintenance"},
                              previous_section_levels={"S1-S2": "maintenance"}) == []
    assert events_from_report(report, AlertConfig(enabled=False)) == []


def test_bad_configuration_is_refused():
    for bad in ({"webhook_urls": ["ftp://x"]}, {"email_to": ["a@b.c, d@e.f"]}, {"max_attempts": 0},
                {"backoff_s": -1}, {"hooks": []}, {"urgent_levels": [""]}):
        with pytest.raises(AlertConfigError):
            AlertConfig.from_dict(bad)


def test_cli_alert_send(report, receiver, tmp_path, capsys):
    from trackscope.cli import main

    (tmp_path / "r.json").write_text(json.dumps(report.to_dict()), encoding="utf-8")
    (tmp_path / "cfg.json").write_text(json.dumps({"webhook_urls": [receiver.url]}), encoding="utf-8")
    args = ["alert", "send", str(tmp_path / "r.json"), "--config", str(tmp_path / "cfg.json"),
            "--store", str(tmp_path / "state.json")]
    assert main(args) == 0 and len(receiver.bodies) == 2
    assert main(args) == 0 and len(receiver.bodies) == 2  # deduplicated through the state file
    (tmp_path / "cfg.json").write_text(json.dumps({"webhook_urls": ["mailto:x"]}), encoding="utf-8")
    assert main(args) == 2 and "http" in capsys.readouterr().err
