"""Every named import between the dashboard's ES modules resolves to an export of the module it names.

The pages have no build step, so a renamed or moved export only shows in the browser, as a module that
fails to load and a page that stays empty; this check finds it in a second, without Chromium.
"""

from __future__ import annotations

import re
from pathlib import Path

JS_DIR = Path(__file__).resolve().parents[1] / "frontend" / "js"
_DECL = re.compile(r"^export\s+(?:async\s+)?(?:function\*?|const|let|var|class)\s+([A-Za-z_$][\w$]*)", re.M)
_LIST = re.compile(r"^export\s*\{([^}]*)\}", re.M | re.S)
_IMPORT = re.compile(r"^import\s*\{([^}]*)\}\s*from\s*['\"]\./([\w.-]+)['\"]", re.M | re.S)


def _names(group: str, side: int) -> set[str]:
    out = set()
    for part in group.split(","):
        part = part.strip()
        if part:
            out.add(part.split(" as ")[side].strip())
    return out


def _exports(text: str) -> set[str]:
    names = set(_DECL.findall(text))
    for group in _LIST.findall(text):
        names |= _names(group, -1)
    return names


def test_named_imports_between_modules_resolve():
    modules = {p.name: p.read_text(encoding="utf-8") for p in JS_DIR.glob("*.js")}
    exports = {name: _exports(text) for name, text in modules.items()}
    missing = []
    n_checked = 0
    for name, text in modules.items():
        for group, target in _IMPORT.findall(text):
            for imported in _names(group, 0):
                n_checked += 1
                if target not in modules:
                    missing.append(f"{name}: imports from {target}, which does not exist")
                elif imported not in exports[target]:
                    missing.append(f"{name}: {imported!r} is not exported by {target}")
    assert n_checked > 50  # the pages import across modules; finding none means the pattern broke
    assert not missing, "\n".join(missing)
