"""Full-page screenshots of every dashboard page for a human review (a tool, not a test).

    .venv/bin/python -m tests.browser.review serve --data-dir /tmp/ts-review      # keeps running
    .venv/bin/python -m tests.browser.review shots --data-dir /tmp/ts-review --out /tmp/ts-shots

``serve`` starts the real server with the browser-test scenario (tests/browser/scenario.py: the
test line with its reference, an older and a newer run on it, a run on no line, a failed run) and
writes the address and the run ids to ``<data-dir>/scenario.json``. ``shots`` logs in with headless
Chromium and writes full-page PNGs of each page at 1400 px and 1024 px wide into ``--out`` (keep it
outside the repository or in a gitignored folder). ``--upload`` also uploads a run through the
upload page and captures it while the analysis runs and after it finished.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from .conftest import CHROMIUM, CHROMIUM_ARGS, ENGINEER, login, running_server
from . import scenario

WIDTHS = (1400, 1024)


def serve(data_dir: Path) -> None:
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # `kill` stops the server too (finally blocks run)
    data_dir.mkdir(parents=True, exist_ok=True)
    work = data_dir / "work"
    work.mkdir(exist_ok=True)
    with running_server(data_dir) as srv:
        line = scenario.setup_line(srv, work)
        new = scenario.simulate_new_run(work, line["line"])
        new_meta = json.loads(new["metadata"].read_text())
        new_meta.update({"started_at": "2026-12-10T08:15:00+09:00", "device": "phone-07", "train": "EMU-1203"})
        new_id = scenario.upload(srv, new["log"], new_meta)
        unplaced = scenario.upload_unplaced_run(srv, work)
        failed = scenario.upload_failing_run(srv, work)
        for rid in (line["old_run_id"], new_id, unplaced, failed):
            scenario.wait_for(srv, rid)
        info = {"base_url": srv.base_url, "old_run": line["old_run_id"], "new_run": new_id,
                "unplaced_run": unplaced, "failed_run": failed, "new_log": str(new["log"])}
        (data_dir / "scenario.json").write_text(json.dumps(info, indent=1))
        print(json.dumps(info), flush=True)
        while srv.proc.poll() is None:
            time.sleep(1)


def pages(info: dict) -> dict[str, str]:
    code = scenario.LINE_CODE
    return {
        "lines": "/",
        "section_exceed": f"/lines/{code}/sections/S1-S2",
        "section_clean": f"/lines/{code}/sections/S2-S3",
        "run_line": f"/runs/{info['new_run']}",
        "run_noline": f"/runs/{info['unplaced_run']}",
        "run_failed": f"/runs/{info['failed_run']}",
        "runs": "/runs",
        "runs_filtered": f"/runs?line={code}&status=done",
        "upload": "/upload",
    }


def shots(data_dir: Path, out: Path, only: list[str] | None, upload: bool) -> None:
    from playwright.sync_api import sync_playwright

    info = json.loads((data_dir / "scenario.json").read_text())
    base = info["base_url"]
    out.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        for width in WIDTHS:
            ctx = browser.new_context(viewport={"width": width, "height": 900}, timezone_id="Europe/Berlin")
            page = ctx.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            login(page, base, ENGINEER)
            for name, path in pages(info).items():
                if only and name not in only:
                    continue
                page.goto(base + path)
                page.wait_for_function("document.body.dataset.ready === '1'", timeout=60_000)
                page.wait_for_timeout(600)  # plotly's responsive relayout
                target = out / f"{name}_{width}.png"
                page.evaluate("window.scrollTo(0, 0)")
                page.screenshot(path=str(target), full_page=True)
                print(target, flush=True)
            if upload and width == WIDTHS[0]:
                upload_shots(page, base, info, out, width)
            if errors:
                print("JavaScript errors:", errors)
            ctx.close()
        browser.close()


def upload_shots(page, base: str, info: dict, out: Path, width: int) -> None:
    """Upload a copy of the newer run (a new file: one extra comment line) and capture the progress."""
    src = Path(info["new_log"])
    copy = out / f"upload_copy_{int(time.time())}.csv"
    copy.write_text(f"# review copy: {time.time()}\n" + src.read_text())
    page.goto(base + "/upload")
    page.wait_for_selector("#upload-form")
    page.set_input_files("#file-input", str(copy))
    page.select_option("#meta-line", scenario.LINE_CODE)
    page.click("#upload-submit")
    page.wait_for_selector("#analysis:not(.hidden)", timeout=60_000)
    page.wait_for_timeout(1500)
    page.screenshot(path=str(out / f"upload_during_{width}.png"), full_page=True)
    page.wait_for_selector("#upload-done, #upload-error", timeout=240_000)
    page.screenshot(path=str(out / f"upload_after_{width}.png"), full_page=True)
    copy.unlink()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve")
    s.add_argument("--data-dir", type=Path, required=True)
    t = sub.add_parser("shots")
    t.add_argument("--data-dir", type=Path, required=True)
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--only", nargs="*")
    t.add_argument("--upload", action="store_true")
    a = ap.parse_args()
    if a.cmd == "serve":
        serve(a.data_dir)
    else:
        shots(a.data_dir, a.out, a.only, a.upload)


if __name__ == "__main__":
    main()
