# Two commands do all the setup on a fresh machine:
#   make demo   -- simulate sample data if missing, run the pipeline on sample_data/, write results + recordings to out/
#   make test   -- run the test suite (what CI runs)
#   make notebooks -- execute notebooks/*.py headless, writing their .ipynb with outputs
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test lint sample-data bench notebooks clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[test]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/giirs demo --out out

test: $(STAMP)
	$(PY) -m ruff check giirs viz tests benchmarks notebooks
	$(PY) -m pytest

sample-data: $(STAMP)
	$(VENV)/bin/giirs simulate --sample-data sample_data

bench: $(STAMP)
	$(PY) benchmarks/run_all.py

# Execute every notebooks/*.py (jupytext, the source) headless and write its paired .ipynb
# with the outputs (GIIRS_NOTEBOOK_SMALL=1 for the quick runs the tests make).
notebooks: $(STAMP)
	$(PY) tests/notebook_runner.py

clean:
	rm -rf $(VENV) out .pytest_cache
