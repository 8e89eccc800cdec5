# Two entry points: `make demo` and `make test`. Each installs whatever is missing first and is
# idempotent: a stamp file records the pyproject it installed, so a second run installs nothing.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.diffav-installed
OUT ?= demo_out

.PHONY: demo test bench setup llvm clean

setup: llvm $(STAMP)

# Dr.Jit 1.5 aborts with Debian's default LLVM 15 on AVX-512 CPUs; install libllvm19 when no
# LLVM >= 16 is present. DRJIT_LIBLLVM_PATH, when set, wins and nothing is installed.
llvm:
	@bash tools/ensure_llvm.sh

$(VENV)/bin/python:
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(VENV)/bin/pip install -q "torch==2.13.0"
	$(VENV)/bin/pip install -q -e ".[dev]"
	@cp pyproject.toml $(STAMP)

demo: setup
	$(VENV)/bin/diffav demo --out $(OUT)

# MediaPipe 0.10.14, the real keypoint and person-mask model of `diffav avatar` and `diffav
# register`, pins protobuf < 5, which the dev extra's TensorBoard refuses. So its tests get it
# from a side folder that only they put on PYTHONPATH (tests/test_mediapipe.py); numpy and cv2
# still come from the venv. A failed download only skips those tests.
MPSITE := .mediapipe_site
MEDIAPIPE_PKGS := "mediapipe==0.10.14" "protobuf==4.25.9" flatbuffers matplotlib contourpy cycler fonttools kiwisolver pyparsing python-dateutil six

$(MPSITE)/.installed: | $(STAMP)
	-rm -rf $(MPSITE) && $(VENV)/bin/pip install -q --target $(MPSITE) --no-deps $(MEDIAPIPE_PKGS) && touch $@

test: setup $(MPSITE)/.installed
	$(PY) -m pytest -q tests

bench: setup
	$(PY) eval/bench_render.py

clean:
	rm -rf $(OUT) tests/_failures $(MPSITE)
