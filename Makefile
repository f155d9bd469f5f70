# eqrl-offline: every target bootstraps .venv from a Python >= 3.12 (PATH or pyenv).
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export HF_HUB_OFFLINE := 1
export MUJOCO_GL ?= egl
export PYTHONUNBUFFERED := 1
# fast (the CPU's own kernels) or reproducible (oneMKL's COMPATIBLE branch: the same bits on any x86-64 CPU)
NUMERICS ?= $(or $(EQRL_NUMERICS),fast)
# pytest worker processes for `make test` / `make test-fast` (pytest-xdist; each test file stays on one worker)
TEST_WORKERS ?= 2

.PHONY: setup test test-fast test-learning lint demo bench bench-quick testbed aloha headroom variants finetune paper-table viz-check lerobot-pipeline lerobot-images lerobot-envs online docs findings clean

$(STAMP): pyproject.toml
	@set -e; \
	if [ ! -x $(PY) ]; then \
	  base=$$(scripts/find-python.sh); \
	  echo "creating $(VENV) with $$base"; \
	  "$$base" -m venv $(VENV); \
	fi; \
	$(PY) -m pip install -q --upgrade pip; \
	$(PY) -m pip install -q -e '.[dev,aloha,pusht,vla]'; \
	touch $(STAMP)

setup: $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check eqrl_cli eqrl_offline tests scripts

test: $(STAMP) lint
	bash scripts/install_browser.sh
	$(VENV)/bin/pytest -n $(TEST_WORKERS) --dist loadfile -m "not learning" --durations=25

test-fast: $(STAMP) lint
	$(VENV)/bin/pytest -n $(TEST_WORKERS) --dist loadfile -m "not slow and not learning"

test-learning: $(STAMP)
	$(VENV)/bin/pytest -m learning

demo: $(STAMP)
	EQRL_NUMERICS=$(NUMERICS) bash scripts/demo.sh

bench: $(STAMP)
	bash scripts/bench.sh full

bench-quick: $(STAMP)
	bash scripts/bench.sh quick

testbed: $(STAMP)
	bash scripts/testbed.sh full

aloha: $(STAMP)
	bash scripts/aloha.sh full

headroom: $(STAMP)
	bash scripts/headroom.sh full

variants: $(STAMP)
	bash scripts/variants.sh

finetune: $(STAMP)
	bash scripts/finetune.sh

docs: $(STAMP)
	$(PY) -m eqrl_cli.docs

findings: $(STAMP)
	$(PY) -m eqrl_offline.report.findings reports

paper-table: $(STAMP)
	bash scripts/paper_table.sh

viz-check: $(STAMP)
	bash scripts/viz_check.sh

lerobot-pipeline: $(STAMP)
	bash scripts/run_doc.sh docs/tutorial-own-policy.md

lerobot-images: $(STAMP)
	bash scripts/lerobot_images.sh

lerobot-envs: $(STAMP)
	bash scripts/lerobot_envs.sh

online: $(STAMP)
	bash scripts/online.sh

clean:
	rm -rf demo-out .pytest_cache .ruff_cache
