# TransDiff platform. Every target that runs code creates .venv first when it is missing.
SHELL := /bin/bash
VENV ?= .venv
BIN := $(VENV)/bin
# CPU build from this machine's disk; GPU users: make install TORCH_SPEC='torch==2.13.0 --index-url <cuda index>'
TORCH_SPEC ?= torch==2.13.0
ARGS ?=
NAME ?=
RUN ?=
DIRS ?=
# the test suite's worker processes: one a core, at most 4 (each holds torch and its toy models)
TEST_WORKERS ?= $(shell n=$$(nproc); echo $$(( n < 4 ? n : 4 )))
export PROJECT_ROOT := $(CURDIR)
export WANDB_MODE ?= offline
export WANDB_SILENT ?= true

.DEFAULT_GOAL := help
.PHONY: help install llvm test train eval sweep resume tables data demo cpu cpu-grasp results results-grasp weights grasp \
	bench bench-globalopt bench-infer check-install \
	lint clean-outputs

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-14s %s\n", $$1, $$2}'
	@echo "  Hydra overrides: ARGS='experiment=smoke trainer.max_epochs=1'; sweeps: NAME=<file in sweeps/>; resume: RUN=<run dir>"

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $(TORCH_SPEC)
	$(BIN)/pip install --quiet -e '.[dev]'
	@$(MAKE) --no-print-directory llvm
	touch $@

install: $(BIN)/.installed ## create .venv with torch and the package (editable, dev extras), and libllvm19 if allowed

# Mitsuba's llvm_ad_rgb variant renders 3-4x faster than scalar_rgb, and needs an LLVM that can compile Dr.Jit's
# kernels: Debian 12 ships LLVM 14 and 15, which cannot; its libllvm19 package (Ubuntu has it too) can. Never fails:
# without it the renderer probes the LLVM it finds and falls back to scalar_rgb (transdiff.synth.render).
llvm: ## install Debian/Ubuntu's libllvm19 (3-4x faster rendering) when root or passwordless sudo may, else say how
	@if dpkg-query -W -f='$${Status}' libllvm19 2>/dev/null | grep -q 'ok installed'; then exit 0; fi; \
	if ! command -v apt-get >/dev/null; then \
		echo "note: Mitsuba renders 3-4x faster with LLVM 19: install it and set DRJIT_LIBLLVM_PATH to its libLLVM"; \
		exit 0; fi; \
	if [ "$$(id -u)" = 0 ]; then sudo=; elif sudo -n true 2>/dev/null; then sudo="sudo -n"; else \
		echo "note: for Mitsuba's 3-4x faster renderer (llvm_ad_rgb) run: sudo apt-get install libllvm19"; \
		exit 0; fi; \
	echo "installing libllvm19 with apt-get (Mitsuba's 3-4x faster renderer, llvm_ad_rgb)"; \
	($$sudo apt-get update -qq && $$sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null) \
		|| echo "note: apt-get could not install libllvm19: Mitsuba renders with scalar_rgb, 3-4x slower"

test: install ## run the test suite, one pytest-xdist worker a core (TEST_WORKERS=1: in one process)
	$(BIN)/pytest -q -n $(TEST_WORKERS)

train: install ## train: make train ARGS='experiment=smoke'
	$(BIN)/transdiff-train $(ARGS)

eval: install ## evaluate: make eval ARGS='model=raw data=cleargrasp data.root=<dir> save_predictions=true'
	$(BIN)/transdiff-eval $(ARGS)

sweep: install ## Hydra multirun of sweeps/NAME.yaml: make sweep NAME=baselines [ARGS=...]
	@if [ -z "$(NAME)" ] || [ ! -f sweeps/$(NAME).yaml ]; then \
		echo "usage: make sweep NAME=<one of: $$(ls sweeps | sed 's/\.yaml//' | tr '\n' ' ')>"; exit 2; fi
	@# a sweep file built on /eval evaluates checkpoints; the others train
	if grep -q '^  - /eval' sweeps/$(NAME).yaml; then entry=transdiff-eval; else entry=transdiff-train; fi; \
	$(BIN)/$$entry --config-dir sweeps --config-name $(NAME) $(ARGS)

resume: install ## continue a run where it stopped: make resume RUN=outputs/train/runs/<stamp>
	@if [ -z "$(RUN)" ] || [ ! -f "$(RUN)/.hydra/config.yaml" ]; then \
		echo "usage: make resume RUN=<run dir holding .hydra/config.yaml>"; exit 2; fi
	$(BIN)/transdiff-train --config-path "$(abspath $(RUN))/.hydra" --config-name config \
		hydra.run.dir="$(abspath $(RUN))" resume=true $(ARGS)

tables: install ## the paper's tables from runs' metrics.json: make tables DIRS='<multirun dir> [<run dir>...]'
	@if [ -z "$(DIRS)" ]; then echo "usage: make tables DIRS='<run or multirun dir> [...]'"; exit 2; fi
	$(BIN)/transdiff-tables $(DIRS)

data: install ## generate the cpu synthetic set (data/synthetic-cpu); resumable: rerun to continue
	$(BIN)/transdiff-generate profile=cpu $(ARGS)

demo: install ## the main job end to end on generated data; writes outputs/demo/REPORT.md
	$(BIN)/python -m transdiff.demo $(ARGS)

cpu: install ## the whole cpu profile (conf/stages/cpu.yaml): data, every model, evaluation, bench -> outputs/cpu/REPORT.md (85-90 min on 2 cores)
	$(BIN)/python -m transdiff.stages cpu $(ARGS)

cpu-grasp: install ## make cpu, then the 120-scene grasp table of its models (2-3 hours more on 2 cores)
	$(BIN)/python -m transdiff.stages cpu $(ARGS) --with grasp

results: install ## the published weights (weights/cpu) on the cpu set's test splits: the README's tables -> outputs/results/REPORT.md
	$(BIN)/python -m transdiff.stages results $(ARGS)

results-grasp: install ## make results, then the 120-scene grasp table of the published weights (4-5 hours on 2 cores)
	$(BIN)/python -m transdiff.stages results $(ARGS) --with grasp

weights: install ## publish make cpu's models into weights/cpu (half precision, model card); ARGS=--replace overwrites the published set
	$(BIN)/transdiff-export outputs/cpu --out weights/cpu $(ARGS)

grasp: install ## grasp evaluation in PyBullet: make grasp ARGS='method=ground_truth num_scenes=20' (-m method=a,b,...: a table)
	$(BIN)/transdiff-grasp $(ARGS)

bench: install ## time per stage, memory and tables of the trained cpu profile -> outputs/bench/<stamp>/REPORT.md
	$(BIN)/python benchmarks/bench_pipeline.py $(ARGS)

bench-globalopt: install ## time the depth2depth global optimization at 256x144, 320x240, 640x480
	$(BIN)/python benchmarks/bench_globalopt.py $(ARGS)

bench-infer: install ## time transdiff-infer on the real fixture frame: start-up, one frame, a folder of 20 copies
	$(BIN)/python benchmarks/bench_infer.py $(ARGS)

check-install: ## a built wheel in a fresh venv, run from outside the checkout (what CI checks after make test)
	.ci/check-install '$(TORCH_SPEC)'

lint: install ## ruff
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

clean-outputs: ## delete everything under outputs/ (runs, checkpoints, reports)
	find outputs -mindepth 1 ! -name .gitkeep -exec rm -rf {} +
