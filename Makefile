# OmniFit: two-command setup. Every target bootstraps .venv idempotently.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.omnifit-installed
TORCH_PIN := torch==2.13.0
SYSTEM_LIBS := libosmesa6 libgl1 libopengl0

.PHONY: demo test test-all bench lint system-libs venv clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	@# CPU machines: the pinned CPU wheel first (a plain `torch` pulls a multi-GB CUDA build).
	@$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q $(TORCH_PIN)
	$(BIN)/python -m pip install -q -e '.[dev,ray]'
	@# compile the fitter's numba kernels once (cached on disk), not in the first fit of a session
	$(BIN)/python -m omnifit_model.fitting.warm
	@touch $(STAMP)

venv: system-libs $(STAMP)

system-libs:
	@bash scripts/system_libs.sh $(SYSTEM_LIBS)

demo: venv
	PYOPENGL_PLATFORM=osmesa $(BIN)/omnifit demo --out runs/demo

test: venv
	@# the architecture contract first (pyproject.toml [tool.importlinter], docs/architecture.md): about a second
	$(BIN)/lint-imports --no-cache --no-logo
	PYOPENGL_PLATFORM=osmesa $(BIN)/python -m pytest -q -m "not slow"

test-all: venv
	PYOPENGL_PLATFORM=osmesa $(BIN)/python -m pytest -q

bench: venv
	PYOPENGL_PLATFORM=osmesa $(BIN)/python benchmarks/run_all.py

lint: venv
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports --no-cache --no-logo

clean:
	rm -rf $(VENV) runs .pytest_cache
