# Two commands do all set-up: `make demo` (the main job) and `make test` (the test suite).
# Both create or refresh the local virtual environment in .venv from the project's own files.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: install demo test bench gpu-check screenshots clean

$(STAMP): pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	# torch is pinned inside pyproject.toml, so this single call cannot pull a CUDA build.
	$(VENV)/bin/pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/eon demo

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q tests

bench: $(STAMP)
	$(VENV)/bin/pip install --quiet -e '.[test,bench]'
	$(VENV)/bin/python bench/performance.py

# on a machine with a CUDA device: 100 training steps, eon verify and inference timing on the GPU
gpu-check: $(STAMP)
	$(VENV)/bin/python bench/gpu_check.py

# the README's pictures (docs/*.png) from runs/demo (`make demo`) and a short training, rendered by
# the rerun viewer headless; needs Xvfb and a Vulkan driver (Debian: xvfb mesa-vulkan-drivers)
screenshots: $(STAMP)
	$(VENV)/bin/python bench/screenshots.py

clean:
	rm -rf $(VENV) runs
