# feltcli: `make demo` runs the pipeline end to end on the example dataset; `make test` runs the suite.
# Both work from a fresh clone with only the package registries reachable.

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
FELT := $(VENV)/bin/felt
# The CPU wheel lies on this project's machines; a user with a GPU sets TORCH_SPEC to their build.
TORCH_SPEC ?= torch==2.13.0
ZARR2_VENV ?= .venv-zarr2
DEMO ?= demo

.PHONY: venv demo test lint bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH_SPEC)"
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

venv: $(VENV)/.installed

# A separate environment with zarr-python 2.x: the format-2 compatibility tests open our stores with it.
$(ZARR2_VENV)/.installed:
	$(PYTHON) -m venv $(ZARR2_VENV)
	$(ZARR2_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(ZARR2_VENV)/bin/python -m pip install --quiet 'zarr>=2.18,<3' 'numcodecs<0.16' imagecodecs numpy
	touch $@

demo: venv
	bash examples/demo.sh $(DEMO) $(VENV)

# pytest's exit code 5 (no tests collected) is turned into a failure on purpose.
test: venv $(ZARR2_VENV)/.installed
	FELT_ZARR2_PYTHON=$(abspath $(ZARR2_VENV))/bin/python $(PY) -m pytest -q; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

lint: venv
	$(VENV)/bin/ruff check src tests bench examples

# Each benchmark prints its figure against a bound measured in the same run (see each file's docstring).
BENCHES ?= sync encoder train augment latency metrics distributed_augment startup merge lerobot_export lerobot_augment

bench: venv
	set -e; for b in $(BENCHES); do echo "== bench/$${b}_bench.py"; $(PY) bench/$${b}_bench.py; done

clean:
	rm -rf $(DEMO) runs .pytest_cache
