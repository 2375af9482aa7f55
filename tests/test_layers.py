"""Layers that hold: no module of ``backend/trackscope`` imports from a layer above its own.

Every import is read with ``ast`` -- top-level and function-local, ``import x`` and
``from x import y``, absolute and relative -- so an import hidden in a function counts too.
The layer table below is the one place that says which package sits where (docs/ARCHITECTURE.md
describes it); add a new package to it where it belongs.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "backend" / "trackscope"

#: The layers, lowest first. A module may import from its own layer and from every layer below,
#: never from a layer above. A module belongs to the entry with the longest matching prefix
#: ("trackscope" itself is only the package root: version numbers).
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    # pure numerics of the track (PSD, versines, filters, statistics, tolerances, the line model,
    # the earth, the quasi-static curving model) and the result records; nothing from estimation
    ("track", ("trackscope", "trackscope.track", "trackscope.results")),
    # vehicle models, state space, Kalman filter + smoother, profile estimator, calibration
    ("estimation", ("trackscope.estimation",)),
    # forward simulation of vehicles, devices, whole runs over lines
    ("simulate", ("trackscope.simulate",)),
    # log reading and validation, orientation, speed and distance, placement, references, curves
    ("ingest", ("trackscope.ingest",)),
    # the one analysis function, and the measure-set / ride-quality channels it adds to a profile
    ("pipeline", ("trackscope.pipeline", "trackscope.channels", "trackscope.vehicle_calibration")),
    # analyses over many runs (science, no database): multi-run fusion, reports, alerts
    ("fleet", ("trackscope.fusion", "trackscope.reports", "trackscope.alerts", "trackscope.fleet_calibration")),
    # benchmarks (they run the pipeline and the simulator)
    ("bench", ("trackscope.bench",)),
    # the service, bottom up
    # settings, packaged resources (frontend, migrations, demo data) and the free-port helper
    ("config", ("trackscope.config", "trackscope.resources", "trackscope.net")),
    ("db", ("trackscope.db",)),
    ("auth", ("trackscope.auth",)),  # roles, accounts and keys: below worker and api
    ("worker", ("trackscope.worker",)),
    ("api", ("trackscope.api",)),
    ("commands", ("trackscope.commands", "trackscope.cli")),
)

#: Layer pairs that must stay apart although the order would allow it: (importer, imported) -> why.
SEPARATE: dict[tuple[str, str], str] = {
    ("ingest", "simulate"): "ingest reads real recordings: the forward models both use live in track/",
}

#: Violations known and owned by an open issue: (importing module, imported module) -> owner.
#: The test fails when one of them is gone too, so that this list cannot go stale.
KNOWN_VIOLATIONS: dict[tuple[str, str], str] = {}


def _layer_index(module: str) -> int | None:
    best, best_len = None, -1
    for i, (_name, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            exact_only = prefix == "trackscope"
            if module == prefix or (not exact_only and module.startswith(prefix + ".")):
                if len(prefix) > best_len:
                    best, best_len = i, len(prefix)
    return best


def _module_name(path: Path, root: Path = PACKAGE_DIR.parent) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, root: Path = PACKAGE_DIR.parent) -> list[tuple[str, int]]:
    """Every trackscope module ``path`` imports, with the line number (all nesting levels).

    ``root`` is the directory that holds the ``trackscope`` package.
    """
    module = _module_name(path, root)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # "from trackscope.track import line" imports the module trackscope.track.line
            found += [(f"{target}.{alias.name}", node.lineno) if _is_module(f"{target}.{alias.name}", root)
                      else (target, node.lineno) for alias in node.names]
    return [(name, line) for name, line in found if name == "trackscope" or name.startswith("trackscope.")]


def _is_module(name: str, root: Path) -> bool:
    rel = root / Path(*name.split("."))
    return rel.with_suffix(".py").is_file() or (rel / "__init__.py").is_file()


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE_DIR.rglob("*.py") if "__pycache__" not in p.parts)


def _violations() -> dict[tuple[str, str], str]:
    out = {}
    for path in _modules():
        module = _module_name(path)
        own = _layer_index(module)
        for target, line in _imports(path):
            other = _layer_index(target)
            if other is None or own is None:
                continue
            apart = SEPARATE.get((LAYERS[own][0], LAYERS[other][0]))
            if other > own or apart:
                why = f" ({apart})" if apart else ""
                out[(module, target)] = (f"{path.relative_to(PACKAGE_DIR.parent)}:{line}: {module} "
                                         f"(layer {LAYERS[own][0]}) imports {target} (layer {LAYERS[other][0]}){why}")
    return out


def test_every_module_has_a_layer():
    """A new package must be put into LAYERS (where it belongs), not slip through unchecked."""
    missing = [_module_name(p) for p in _modules() if _layer_index(_module_name(p)) is None]
    assert not missing, f"add these modules' packages to LAYERS in {Path(__file__).name}: {missing}"


def test_no_module_imports_a_layer_above_its_own():
    found = _violations()
    new = [msg for key, msg in sorted(found.items()) if key not in KNOWN_VIOLATIONS]
    assert not new, "imports from a higher layer:\n" + "\n".join(new)


def test_known_violations_are_still_there():
    """A fixed violation must leave KNOWN_VIOLATIONS, so the list stays true."""
    gone = [f"{k[0]} -> {k[1]} ({why})" for k, why in KNOWN_VIOLATIONS.items() if k not in _violations()]
    assert not gone, "remove from KNOWN_VIOLATIONS (fixed): " + "; ".join(gone)


@pytest.mark.parametrize("source, expected", [
    ("from trackscope.pipeline import analyze_run\n", "trackscope.pipeline"),
    ("def f():\n    from trackscope.simulate import line_run\n", "trackscope.simulate.line_run"),
    ("import trackscope.db.session as s\n", "trackscope.db.session"),
    ("from ..ingest.reader import LogError\n", "trackscope.ingest.reader"),
])
def test_the_checker_sees_every_import_form(tmp_path, source, expected):
    """Top-level, function-local, aliased and relative imports are all found (so the layer test
    above can fail), and each of these is a violation when a track module makes it."""
    for name in ("track/probe.py", "pipeline.py", "ingest/reader.py", "db/session.py", "simulate/line_run.py"):
        p = tmp_path / "trackscope" / name
        p.parent.mkdir(parents=True, exist_ok=True)
        (p.parent / "__init__.py").touch()
        p.write_text("")
    probe = tmp_path / "trackscope" / "track" / "probe.py"
    probe.write_text(source)
    assert [name for name, _line in _imports(probe, tmp_path)] == [expected]
    assert _layer_index(_module_name(probe, tmp_path)) < _layer_index(expected)


def test_no_import_cycles():
    """No two modules import each other, directly or through others (function-local imports
    count too: a cycle hidden in a function is still a cycle)."""
    graph = {}
    for path in _modules():
        module = _module_name(path)
        graph[module] = {t for t, _line in _imports(path) if t != module and not module.startswith(t + ".")}
    # iterative depth-first search for a back edge
    state: dict[str, int] = {}
    for root in graph:
        if root in state:
            continue
        stack = [(root, iter(sorted(graph[root])))]
        state[root] = 1
        path = [root]
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                state[node] = 2
                stack.pop()
                path.pop()
                continue
            if nxt not in graph:
                continue
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt):] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(sorted(graph[nxt]))))
                path.append(nxt)
