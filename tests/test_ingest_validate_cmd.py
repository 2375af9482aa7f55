"""`trackscope validate LOG` prints the verdict and exits 0 (usable) or 1 (rejected)."""

from __future__ import annotations

import json
import re
from pathlib import Path

from bad_logs.make_corpus import log_bytes, synthetic_frame
from trackscope.cli import main

FILES = Path(__file__).parent / "bad_logs" / "files"


def test_good_log_ok_with_full_report(tmp_path, capsys):
    p = tmp_path / "run1.csv.gz"
    p.write_bytes(log_bytes(synthetic_frame(duration_s=40.0), gz=True))
    assert main(["validate", str(p), "--full"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"OK {p}: 4000 rows, 100 Hz")
    assert re.search(r"tilt: roll \+(1\.9\d|2\.0\d)°, pitch -(2\.9\d|3\.0\d)°", out), out
    assert "distance 0." in out


def test_rejected_log_prints_one_reason(capsys):
    assert main(["validate", str(FILES / "semicolons.csv")]) == 1
    out = capsys.readouterr().out.strip()
    assert out.startswith("REJECTED") and "separated by semicolons" in out and "\n" not in out


def test_sidecar_metadata_is_used(tmp_path, capsys):
    p = tmp_path / "run2.csv"
    p.write_bytes(log_bytes(synthetic_frame(duration_s=20.0)))
    (tmp_path / "run2.json").write_text(json.dumps({"sensor": {"acc_convention": "android"}}))
    assert main(["validate", str(p), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["metadata"].endswith("run2.json")
    assert "contradicts the data" in out["errors"][0]
    (tmp_path / "run2.json").write_text(json.dumps({"sensor": {"acc_convention": "ios"}}))
    assert main(["validate", str(p), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["facts"]["fs_hz"] == 100.0 and out["facts"]["acc_convention"] == "ios"
