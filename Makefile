# labelgen: the two commands are `make demo` and `make test`; both set up .venv on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# The CPU wheel by default; users with CUDA pass e.g. TORCH_SPEC="torch==2.13.0 --index-url <their CUDA index>".
# The set-up records it in $(VENV)/.torch-spec: a different TORCH_SPEC later replaces the installed torch.
DEFAULT_TORCH_SPEC := torch==2.13.0
TORCH_SPEC ?= $(DEFAULT_TORCH_SPEC)
TORCH_STAMP := $(VENV)/.torch-spec
DATASET ?= tests/data/MOT17-mini
OUT ?= out/labels
DEPTH ?= groundplane
SEGMENTER ?= occluder
WINDOW ?= 8
STRIDE ?= 4
LABEL_ARGS ?=
PYTEST_ARGS ?=

.PHONY: install test test-fast demo demo-deptr labels bench gpu-check clean help FORCE

help:
	@echo "make demo     synthetic sequence -> shards -> soft-label error table (sets up .venv first)"
	@echo "make test     full test suite (sets up .venv first)"
	@echo "make demo-deptr  a deptr-mot shard made offline with stand-ins (random-weight VDA, exact masks)"
	@echo "make labels DATASET=ROOT OUT=DIR [DEPTH=spec SEGMENTER=spec WINDOW=B STRIDE=S LABEL_ARGS=...]"
	@echo "make bench    run the benchmarks in benchmarks/"
	@echo "make gpu-check  real teachers in fp16 on a CUDA GPU: frames/s and peak memory"
	@echo "make clean    remove build outputs and demo shards (keeps .venv)"

# Rewritten only when TORCH_SPEC differs from what it holds, so that only a changed spec makes it newer
# than $(BIN)/labelgen. A venv set up before the stamp existed had the default spec: it is recorded
# with the venv's own date, so the default reinstalls nothing and any other spec replaces torch.
$(TORCH_STAMP): FORCE
	@mkdir -p $(VENV)
	@if [ ! -f $@ ] && [ -f $(BIN)/labelgen ]; then echo '$(DEFAULT_TORCH_SPEC)' > $@; touch -r $(BIN)/labelgen $@; fi
	@if [ "$$(cat $@ 2>/dev/null)" != '$(TORCH_SPEC)' ]; then echo 'TORCH_SPEC is now: $(TORCH_SPEC)'; echo '$(TORCH_SPEC)' > $@; fi

$(BIN)/labelgen: pyproject.toml $(TORCH_STAMP)
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first and pinned, so nothing later pulls a multi-GB CUDA build by accident; a changed
	# TORCH_SPEC uninstalls the old torch first (pip would keep a CPU 2.13.0 for a CUDA 2.13.0 spec)
	$(if $(filter $(TORCH_STAMP),$?),$(BIN)/python -m pip uninstall -q -y torch 2>/dev/null || true)
	$(BIN)/python -m pip install -q $(TORCH_SPEC)
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(BIN)/labelgen

install: $(BIN)/labelgen

test: install
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-fast: install
	$(BIN)/python -m pytest -m "not slow" $(PYTEST_ARGS)

demo: install
	$(BIN)/labelgen demo --out demo_out

demo-deptr: install
	$(BIN)/labelgen demo --profile deptr-mot --out demo_out

labels: install
	$(BIN)/labelgen run $(DATASET) --out $(OUT) --depth $(DEPTH) --segmenter $(SEGMENTER) \
		--window $(WINDOW) --stride $(STRIDE) $(LABEL_ARGS)

bench: install
	for script in benchmarks/bench_*.py; do $(BIN)/python $$script || exit 1; done

gpu-check: install
	$(BIN)/python benchmarks/gpu_check.py

clean:
	rm -rf build *.egg-info demo_out out .pytest_cache .hypothesis
	find . -name __pycache__ -not -path "./$(VENV)/*" -prune -exec rm -rf {} +
