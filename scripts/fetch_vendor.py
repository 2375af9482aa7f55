#!/usr/bin/env python3
"""Fetch or check the third-party browser files in frontend/vendor/ (listed in frontend/vendor/vendor.json).

    python3 scripts/fetch_vendor.py           # fetch every listed file again with `npm pack`, verify, write it
    python3 scripts/fetch_vendor.py --check   # verify the committed files against their sha256 (no network)

Each file is one file of a published npm package at a pinned version. Fetching runs `npm pack NAME@VERSION`
in a temporary folder (the npm client and its configured registry), checks the tarball against the
recorded Subresource-Integrity hash (sha512), takes the file out of it and checks its sha256 before
writing it. The files are committed, so a fresh clone runs offline; this script is for upgrades and for
checking that the committed copy is the published one. To upgrade: change version, integrity (`npm view
NAME@VERSION dist.integrity`) and the file's name in vendor.json, run this script, record the new
sha256 it reports, update the name in frontend/js/charts.js and the pages' preload links.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import io
import json
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

VENDOR = Path(__file__).resolve().parents[1] / "frontend" / "vendor"
MANIFEST = VENDOR / "vendor.json"


def load_manifest() -> dict:
    return json.loads(MANIFEST.read_text(encoding="utf-8"))["files"]


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def check() -> int:
    bad = 0
    for name, spec in load_manifest().items():
        path = VENDOR / name
        if not path.is_file():
            print(f"MISSING {name}")
            bad += 1
            continue
        got = sha256(path.read_bytes())
        ok = got == spec["sha256"]
        bad += not ok
        print(f"{'ok' if ok else 'MISMATCH'} {name} ({spec['package']}@{spec['version']}) sha256 {got}")
        lic = spec.get("license_file")
        if lic and not (VENDOR / lic).is_file():
            print(f"MISSING licence file {lic}")
            bad += 1
    return 1 if bad else 0


def fetch() -> int:
    bad = 0
    for name, spec in load_manifest().items():
        with tempfile.TemporaryDirectory(prefix="ts-vendor-") as tmp:
            out = subprocess.run(["npm", "pack", f"{spec['package']}@{spec['version']}", "--json", "--silent"],
                                 cwd=tmp, capture_output=True, text=True, check=True)
            tgz = Path(tmp) / json.loads(out.stdout)[0]["filename"]
            blob = tgz.read_bytes()
        algo, _, want = spec["integrity"].partition("-")
        got = base64.b64encode(hashlib.new(algo, blob).digest()).decode()
        if got != want:
            print(f"INTEGRITY MISMATCH {spec['package']}@{spec['version']}: {algo}-{got}")
            bad += 1
            continue
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r:gz") as tar:
            data = tar.extractfile(spec["path_in_package"]).read()
            lic = tar.extractfile("package/LICENSE").read() if spec.get("license_file") else None
        digest = sha256(data)
        if digest != spec["sha256"]:
            print(f"SHA256 MISMATCH {name}: {digest} (not written; record it in vendor.json if this is an upgrade)")
            bad += 1
            continue
        (VENDOR / name).write_bytes(data)
        if lic is not None:
            (VENDOR / spec["license_file"]).write_bytes(lic)
        print(f"wrote {name} ({len(data)} bytes) from {spec['package']}@{spec['version']}, sha256 {digest}")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="verify the committed files only (no network)")
    return check() if ap.parse_args().check else fetch()


if __name__ == "__main__":
    sys.exit(main())
