# vusnet: `make train` runs the main job, `make test` the test suite. Both create .venv if missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CORE := $(VENV)/.installed-core

.PHONY: install train test lint bench gpu-check clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip wheel setuptools

# What training needs (`make train`): the package and the human body model it exports from. The body
# asset itself is exported on first use (a VHI config, about 90 s once), so the default trains sooner.
$(CORE): pyproject.toml | $(BIN)/python
	$(BIN)/pip install torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -e '.[human]'
	touch $(CORE)

# Everything (`make install`, `make test`, `make lint`): the test, lint and export extras and the body asset.
$(STAMP): $(CORE)
	$(BIN)/pip install -e '.[test,human,dev,export]'
	$(BIN)/python -m augment.human.asset build
	touch $(STAMP)

install: $(STAMP)

train: $(CORE)
	$(BIN)/vusnet-train $(ARGS)

test: install
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# ruff over the whole tree (pyproject.toml [tool.ruff]); mypy on the modules listed in [tool.mypy] files.
lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

bench: install
	$(BIN)/vusnet-bench raster out=outputs/bench/raster.json
	$(BIN)/vusnet-bench augment fidelity=true out=outputs/bench/augment.json
	$(BIN)/vusnet-bench vhi out=outputs/bench/vhi.json
	$(BIN)/vusnet-bench train out=outputs/bench/train.json
	$(BIN)/vusnet-bench pipeline out=outputs/bench/pipeline.json

# On a CUDA machine: the paper's model at 1333x1068, bf16, fed by 8 workers editing on the fly (<= 8 min).
# Without a GPU it says so and exits 0.
gpu-check: install
	$(BIN)/vusnet-bench gpu out=outputs/bench/gpu.json

clean:
	rm -rf $(VENV) build *.egg-info
