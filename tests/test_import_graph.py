"""The layering: giirs never needs viz (nor Rerun), and viz never runs the pipeline.

``viz`` is called by the pipeline's hook and by the batch runner; it must not import
``giirs.pipeline`` or ``giirs.batch`` (the decision to run a sequence again belongs to the
runner). ``giirs`` imports ``viz`` only inside the functions that make a recorder or a viewer
for the command line and the batch runner.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNNERS = ("giirs.pipeline", "giirs.batch")
#: The giirs modules allowed to import viz, inside a function only.
VIZ_CALLERS = ("giirs/batch/", "giirs/commands/")


def _imports(path: Path) -> list[tuple[str, bool]]:
    """Every module ``path`` imports, with whether the import sits at module level."""
    tree = ast.parse(path.read_text(), str(path))
    top = set(map(id, tree.body))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        out += [(name, id(node) in top) for name in names]
    return out


def _is(name: str, module: str) -> bool:
    return name == module or name.startswith(module + ".")


def _modules(package: str) -> list[str]:
    return sorted(".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
                  for p in (ROOT / package).rglob("*.py"))


def _loaded_after_import(modules: list[str]) -> set[str]:
    """``sys.modules`` of a fresh interpreter after importing ``modules``."""
    code = ("import importlib, json, sys\n"
            f"for m in {modules!r}: importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, cwd=ROOT, timeout=300)
    return set(json.loads(done.stdout.splitlines()[-1]))


def test_no_viz_module_imports_the_pipeline_or_the_batch_runner() -> None:
    found = [(str(p.relative_to(ROOT)), name) for p in sorted((ROOT / "viz").rglob("*.py"))
             for name, _ in _imports(p) if any(_is(name, m) for m in RUNNERS)]
    assert found == []
    loaded = _loaded_after_import(_modules("viz"))
    assert "viz.recorder" in loaded and not [m for m in RUNNERS if m in loaded]


def test_giirs_imports_viz_only_lazily_where_a_recorder_or_viewer_is_made() -> None:
    found = []
    for p in sorted((ROOT / "giirs").rglob("*.py")):
        rel = p.relative_to(ROOT).as_posix()
        for name, at_top in _imports(p):
            if _is(name, "viz") and (at_top or not rel.startswith(VIZ_CALLERS)):
                found.append((rel, name, "module level" if at_top else "in a function"))
    assert found == []
    loaded = _loaded_after_import(["giirs.pipeline", "giirs.batch", "giirs.cli",
                                   "giirs.commands.process", "giirs.recorder"])
    assert "giirs.batch" in loaded
    assert not {m for m in loaded if _is(m, "viz") or _is(m, "rerun")}
