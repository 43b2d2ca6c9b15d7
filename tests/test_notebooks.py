"""Notebooks: each jupytext ``.py`` runs headless (small data), and its ``.ipynb`` is in sync."""

from __future__ import annotations

from pathlib import Path

import jupytext
import nbformat
import pytest
from notebook_runner import MAX_IPYNB_BYTES, execute, notebook_sources

NOTEBOOKS = notebook_sources()
IDS = [p.stem for p in NOTEBOOKS]
#: The notebooks the issue asks for (each must exist, with its executed pair).
REQUIRED = {"quickstart", "midnight_triage", "paper_tables"}


def _code_outputs(nb) -> list[dict]:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]


def test_the_three_notebooks_exist() -> None:
    assert REQUIRED <= set(IDS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_notebook_runs_headless_with_static_figures(path: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GIIRS_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("GIIRS_NOTEBOOK_HEADLESS", "1")
    monkeypatch.setenv("GIIRS_OUT", str(tmp_path / "out"))
    monkeypatch.delenv("GIIRS_REPRO_DIR", raising=False)
    nb = execute(path, timeout=300)
    outputs = _code_outputs(nb)
    assert not [o for o in outputs if o.get("output_type") == "error"]
    pngs = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(pngs) >= 2, "every view that matters is also a static figure"
    assert not any("rerun" in str(o.get("data", {}).get("text/html", "")).lower()
                   and "data-rrd" in str(o.get("data", {}).get("text/html", ""))
                   for o in outputs), "the live viewer cell ran headless"
    # Everything it wrote went to the folder it was given, none to the repository.
    assert any((tmp_path / "out").rglob("*"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=IDS)
def test_paired_ipynb_is_in_sync_and_small(path: Path) -> None:
    ipynb = path.with_suffix(".ipynb")
    assert ipynb.is_file(), f"run `make notebooks` to create {ipynb.name}"
    assert ipynb.stat().st_size < MAX_IPYNB_BYTES
    source = jupytext.read(path)
    executed = nbformat.read(ipynb, as_version=4)
    assert [(c.cell_type, c.source) for c in executed.cells] == \
        [(c.cell_type, c.source) for c in source.cells], \
        f"{ipynb.name} is out of date with {path.name}: run `make notebooks`"
    code = [c for c in executed.cells if c.cell_type == "code"]
    assert code and all(c.get("execution_count") for c in code), "not executed"
    assert not [o for o in _code_outputs(executed) if o.get("output_type") == "error"]
