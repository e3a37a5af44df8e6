"""The layout's one-way flow, enforced: the core never loads rerun or the viewer; readers never load the app.

Two checks: what importing a module really loads (a fresh interpreter per group), and
every import statement in the source, function-level ones included (an import inside a
function runs only on some paths, so the first check alone would miss it).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "immmot"

# package (folder under immmot/) -> top-level names or immmot subpackages it may never import
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),  # core
    "stages": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),
    "filter": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),
    "geometry": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),
    "config": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),
    "io": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),
    "data": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth"),
    "eval": ("rerun", "viewer", "immmot.app", "immmot.bench", "immmot.synth"),
    "synth": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench"),
    "fit": ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.bench", "immmot.synth", "immmot.data"),
}


def _package_of(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0] if len(rel.parts) > 1 else ""


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import statement of the file, at any depth."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out += [(node.lineno, node.module)] + [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def _hits(module: str, forbidden: tuple[str, ...]) -> bool:
    return any(module == f or module.startswith(f + ".") for f in forbidden)


def test_no_module_imports_across_a_boundary() -> None:
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        pkg = _package_of(path)
        if pkg not in FORBIDDEN:
            continue  # app and bench compose everything
        for line, module in _imports(path):
            if _hits(module, FORBIDDEN[pkg]):
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {module}")
    assert not bad, "\n".join(bad)


def test_every_package_is_covered() -> None:
    """A new folder under immmot/ must be given its boundary here."""
    folders = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders - {"app", "bench"} == set(FORBIDDEN) - {""}


_PROBE = """
import importlib, json, pkgutil, sys
import immmot
names = sys.argv[1:]
for n in names:
    m = importlib.import_module(n)
    if hasattr(m, "__path__"):
        for sub in pkgutil.walk_packages(m.__path__, n + "."):
            importlib.import_module(sub.name)
print(json.dumps(sorted(sys.modules)))
"""


@pytest.mark.parametrize("modules,forbidden", [
    (["immmot.tracker", "immmot.run", "immmot.stages", "immmot.filter", "immmot.geometry", "immmot.config"],
     ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.data", "immmot.synth")),
    (["immmot.data"], ("rerun", "viewer", "immmot.app", "immmot.eval", "immmot.synth")),
])
def test_importing_the_core_or_the_readers_loads_no_viewer_pipeline_or_evaluator(modules, forbidden) -> None:
    r = subprocess.run([sys.executable, "-c", _PROBE, *modules], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    loaded = json.loads(r.stdout)
    assert not [m for m in loaded if _hits(m, forbidden)]


def test_public_api() -> None:
    import immmot

    for name in ("Tracker", "TrackerConfig", "load_tracker_config", "Frame", "Detections", "FrameReport", "Sink",
                 "run_tracker"):
        assert getattr(immmot, name) is not None and name in immmot.__all__
    with pytest.raises(AttributeError):
        immmot.no_such_name  # noqa: B018
