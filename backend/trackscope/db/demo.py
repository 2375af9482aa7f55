"""First-start demo data from ``sample_runs/``.

Idempotent: a second ``serve`` finds the lines, the reference and the runs (recognised by their SHA-256)
already stored and adds nothing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path
from typing import Any

from sqlalchemy import select

from trackscope.config import get_settings
from trackscope.db import models as m
from trackscope.db import repo
from trackscope.db.session import session_scope

log = logging.getLogger("trackscope.demo")


def _is_log(p: Path) -> bool:
    # results and truth files of the simulator sit next to the logs
    return not any(tag in p.name for tag in (".profile.", ".truth.", "_profile.", "_truth."))


def _line_code_of_reference(p: Path) -> str:
    stem = p.name.split(".")[0]
    if stem.lower().startswith("reference_"):
        return stem[len("reference_"):]
    return stem.split("_reference")[0]


def _manifest(root: Path) -> dict[str, Any]:
    """``manifest.json`` if present; otherwise found by name: ``*.json`` lines at the top, ``*reference*.csv[.gz]``
    references (line code from the name), ``runs/*.csv[.gz]`` logs with ``<base>.json`` sidecars."""
    path = root / "manifest.json"
    if path.is_file():
        return json.loads(path.read_text())
    lines = sorted(p.name for p in root.glob("*.json") if p.name != "manifest.json")
    runs = []
    logs = sorted(p for pattern in ("*.csv.gz", "*.csv") for p in (root / "runs").glob(pattern) if _is_log(p))
    for p in logs:
        side = p.with_name(p.name.split(".")[0] + ".json")
        runs.append({"path": str(p.relative_to(root)), "metadata": str(side.relative_to(root)) if side.is_file() else None})
    refs = [{"line": _line_code_of_reference(p), "path": p.name}
            for p in sorted(root.glob("*reference*.csv*"))]
    return {"lines": lines, "references": refs, "runs": runs}


def load_demo(root: Path | None = None, url: str | None = None, enqueue=None) -> dict[str, int]:
    """Load lines, references and runs listed in ``sample_runs/manifest.json`` (or found by name).

    ``enqueue(run_id)`` is called for every newly stored run. Returns counts of what was added.
    Problems with one item are logged and skipped; the service starts regardless.
    """
    root = Path(root or get_settings().sample_runs_dir)
    added = {"lines": 0, "references": 0, "runs": 0}
    if not root.is_dir():
        log.info("no demo data at %s", root)
        return added
    try:
        manifest = _manifest(root)
    except (OSError, ValueError) as exc:
        log.warning("demo manifest unreadable: %s", exc)
        return added
    for name in manifest.get("lines", []):
        try:
            with session_scope(url) as db:
                _, changed = repo.upsert_line(db, json.loads((root / name).read_text()))
                added["lines"] += int(changed)
        except Exception as exc:
            log.warning("demo line %s not loaded: %s", name, exc)
    for ref in manifest.get("references", []):
        try:
            with session_scope(url) as db:
                line = db.scalar(select(m.Line).where(m.Line.code == ref["line"]))
                if line is None:
                    raise ValueError(f"unknown line {ref['line']!r}")
                path = root / ref["path"]
                _, created = repo.store_reference(db, line, path.read_bytes(), path.name)
                added["references"] += int(created)
        except Exception as exc:
            log.warning("demo reference %s not loaded: %s", ref.get("path"), exc)
    tmp_dir = get_settings().tmp_dir
    for item in manifest.get("runs", []):
        try:
            path = root / item["path"]
            data_sha = hashlib.sha256(path.read_bytes()).hexdigest()
            meta_path = item.get("metadata")
            metadata = json.loads((root / meta_path).read_text()) if meta_path else {}
            tmp = tmp_dir / f"demo-{data_sha}"
            shutil.copyfile(path, tmp)
            with session_scope(url) as db:
                run, duplicate = repo.add_run(db, tmp_path=tmp, sha256=data_sha, size_bytes=path.stat().st_size,
                                              filename=path.name, metadata=metadata, uploaded_by="demo")
                run_id = run.id
            if not duplicate:
                added["runs"] += 1
                if enqueue is not None:
                    enqueue(run_id)
        except Exception as exc:
            log.warning("demo run %s not loaded: %s", item.get("path"), exc)
    return added
