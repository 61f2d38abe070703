# selenofix: one command each on a fresh clone (install happens when needed).
#   make run IMAGE=sample_images/AS15-M-0297.png   [OUT=runs] [FROM=stage] [TO=stage] [FORCE=1] [ARGS='--set detect.x=1']
#   make test | make bench | make lint | make clean | make samples catalogue figures (need ../shared/data)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
OUT    ?= runs
IMAGE  ?= sample_images/AS15-M-0297.png
STAMP  := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test

.PHONY: install install-test run test bench lint clean

# constraints.txt: the exact tested versions within pyproject.toml's ranges
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e .
	touch $@

# tests also exercise the kornia backend: torch pinned to the CPU build (see README).
$(STAMP_TEST): $(STAMP) pyproject.toml constraints.txt
	$(BIN)/python -m pip install --quiet -c constraints.txt -e ".[dev,gpu]"
	touch $@

install: $(STAMP)
install-test: $(STAMP_TEST)

run: $(STAMP)
	$(BIN)/selenofix run $(IMAGE) --out $(OUT) $(if $(FROM),--from $(FROM)) \
		$(if $(TO),--to $(TO)) $(if $(FORCE),--force) $(ARGS)

test: $(STAMP_TEST)
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

# a --quick run writes beside the documented results, not over them
BENCH_OUT = $(if $(findstring --quick,$(BENCH_ARGS)),bench/results/tmp/quick,bench/results)
BENCH_FIGURES = $(if $(findstring --quick,$(BENCH_ARGS)),$(BENCH_OUT)/img,docs/img)

bench: $(STAMP_TEST)
	mkdir -p $(BENCH_OUT)
	set -e; for f in bench/bench_*.py; do \
		name=$$(basename $$f .py); name=$${name#bench_}; \
		echo "== $$name"; $(BIN)/python $$f --out $(BENCH_OUT)/$$name.json $(BENCH_ARGS); \
	done
	$(BIN)/python scripts/make_bench_figures.py --results $(BENCH_OUT) --out $(BENCH_FIGURES)

# the learned crater detector from scratch on CPU (docs/detector-model.md): data/models/
.PHONY: train-detector
train-detector: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[train]"
	$(BIN)/python scripts/train_detector.py $(TRAIN_ARGS)

# mutation testing of the core, each module against its own tests, in build/mutate/ (about
# 40 min on 2 cores; not part of make test): docs/testing.md. MUTATE_ARGS='--only camera'
.PHONY: mutate
mutate: $(STAMP_TEST)
	nice -n 19 $(BIN)/python scripts/mutate.py $(MUTATE_ARGS)

lint: $(STAMP_TEST)
	$(BIN)/ruff check .

clean:
	rm -rf runs .pytest_cache .ruff_cache build *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +

# Derived data (need ../shared/data beside the checkout); each writes its provenance.
.PHONY: samples catalogue figures
samples: $(STAMP)
	$(BIN)/python scripts/derive_dem_data.py
	$(BIN)/python scripts/derive_isis_data.py
	$(BIN)/python scripts/make_sample_images.py

catalogue: $(STAMP)
	$(BIN)/python scripts/derive_catalogue.py

figures: $(STAMP)
	$(BIN)/python scripts/make_simulator_figures.py
