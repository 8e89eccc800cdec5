# Two entry points: `make demo` and `make test`. Each installs whatever is missing first and is
# idempotent: a stamp file records the pyproject it installed, so a second run installs nothing.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.diffav-installed
COMPILED := $(VENV)/.diffav-compiled
OUT ?= demo_out

.PHONY: demo test bench setup llvm clean anny-cache node-tools

setup: llvm $(STAMP) $(COMPILED) anny-cache node-tools

# Dr.Jit 1.5 aborts with Debian's default LLVM 15 on AVX-512 CPUs; install libllvm19 when no
# LLVM >= 16 is present. DRJIT_LIBLLVM_PATH, when set, wins and nothing is installed.
llvm:
	@bash tools/ensure_llvm.sh

$(VENV)/bin/python:
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip

# --no-compile: byte-compiling every installed module (jax, torch, TensorBoard, ...) cost about
# 1.5 min of a fresh make demo; Python compiles the few modules diffav imports on first use.
$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(VENV)/bin/pip install -q --no-compile "torch==2.13.0"
	$(VENV)/bin/pip install -q --no-compile -e ".[photo,train,register,dev]"
	@$(PY) -c "import mediapipe, google.protobuf, cv2; from torch.utils.tensorboard import SummaryWriter" \
	  || { echo "make: the environment is incomplete (MediaPipe, protobuf, cv2 or TensorBoard does not import)"; exit 1; }
	@cp pyproject.toml $(STAMP)

# The bytecode of what the commands import (about 40 s once): with --no-compile, and where
# PYTHONDONTWRITEBYTECODE is set, every command would compile ~2,300 modules again (3-6 s each).
$(COMPILED): $(STAMP)
	@$(PY) tools/precompile.py
	@touch $(COMPILED)

# Anny builds a model cache on first use (~/.cache/anny, or ANNY_CACHE_DIR); build it here so the
# first demo or test does not pay for it. The ls keeps a warm make from importing anny at all.
ANNY_CACHE := $(or $(ANNY_CACHE_DIR),$(HOME)/.cache/anny)
anny-cache: $(STAMP)
	@ls $(ANNY_CACHE)/v*/build_compact_model_data_*.safetensors >/dev/null 2>&1 \
	  || $(PY) tools/build_anny_cache.py

# The Khronos glTF validator (npm, pinned by tools/node/package-lock.json) for the export tests.
node-tools:
	@bash tools/ensure_node_tools.sh

demo: setup
	$(VENV)/bin/diffav demo --out $(OUT)

test: setup
	$(VENV)/bin/lint-imports
	$(PY) -m pytest -q tests
	@# Other CPUs take other kernel paths: the float comparisons again on torch's scalar ones.
	ATEN_CPU_CAPABILITY=default $(PY) -m pytest -q -m float_sensitive tests

bench: setup
	$(PY) eval/bench_render.py

clean:
	rm -rf $(OUT) tests/_failures
