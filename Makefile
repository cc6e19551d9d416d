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

.PHONY: venv demo test test-lerobot lint bench clean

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

# pytest's exit code 5 (no tests collected) is turned into a failure on purpose; the 15 slowest tests
# are printed at the end of every run, so growth is seen. The tests run in TEST_WORKERS processes
# (pytest-xdist): on the 2-core machine two workers keep both cores busy while a test waits on a
# subprocess or a file; TEST_WORKERS=0 runs them in this one process.
TEST_WORKERS ?= 2

test: venv $(ZARR2_VENV)/.installed
	FELT_ZARR2_PYTHON=$(abspath $(ZARR2_VENV))/bin/python $(PY) -m pytest -q -n $(TEST_WORKERS) --dist worksteal --durations=15; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$rc

# The real LeRobot 0.4.4 loader on what felt writes, in a side environment (about 6 GB; not part of
# `make test`). torchcodec needs the system FFmpeg libraries (Debian: apt-get install -y ffmpeg).
LEROBOT_VENV ?= .venv-lerobot
LEROBOT_TORCH_SPEC ?= torch==2.14.1 torchvision==0.29.1

$(LEROBOT_VENV)/.installed: requirements/lerobot-side.txt
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(LEROBOT_VENV)/bin/python -m pip install --quiet $(LEROBOT_TORCH_SPEC)
	$(LEROBOT_VENV)/bin/python -m pip install --quiet --no-deps lerobot==0.4.4
	$(LEROBOT_VENV)/bin/python -m pip install --quiet -r requirements/lerobot-side.txt
	touch $@

test-lerobot: venv $(LEROBOT_VENV)/.installed
	@ldconfig -p 2>/dev/null | grep -q libavcodec || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then apt-get install -y -q ffmpeg >/dev/null; \
	  else echo "test-lerobot: torchcodec needs the system FFmpeg libraries (apt-get install -y ffmpeg)" >&2; exit 1; fi; }
	FELT_LEROBOT_PYTHON=$(abspath $(LEROBOT_VENV))/bin/python $(PY) -m pytest -q tests/lerobot/test_lerobot_real_loader.py

lint: venv
	$(VENV)/bin/ruff check src tests bench examples

# Each benchmark prints its figure against a bound measured in the same run (see each file's docstring).
BENCHES ?= sync encoder train augment latency metrics distributed_augment startup merge lerobot_export lerobot_augment

bench: venv
	set -e; for b in $(BENCHES); do echo "== bench/$${b}_bench.py"; $(PY) bench/$${b}_bench.py; done

clean:
	rm -rf $(DEMO) runs .pytest_cache
