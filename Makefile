# dockxai: two commands on a fresh machine, `make all` and `make test`.
# Each stage is a real file target, so a second `make all` with nothing changed does nothing and a
# changed input reruns only the stages downstream of it.
SHELL := /bin/bash
.DELETE_ON_ERROR:
.DEFAULT_GOAL := all
# Two cores: the tree fits of different actions run two at a time.
MAKEFLAGS += --jobs=2 --output-sync=target

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.install.stamp
DATA ?= data
SEED ?= 0
# A Dask scheduler (make all SCHEDULER=tcp://host:8786): the fits and closed loops run on its workers.
SCHEDULER ?=
DOCKXAI := $(BIN)/dockxai --data-dir $(DATA) --seed $(SEED)$(if $(SCHEDULER), --scheduler $(SCHEDULER))
# Fits run side by side, so their progress bars are off (their tables still print).
FIT := $(DOCKXAI) --quiet
ACTIONS := f1 f2 f3 a1 a2

AGENT := dockxai/agent/default/docking_agent.pt
EPISODES := $(DATA)/episodes.parquet
LMT := $(DATA)/metrics/lmt.parquet
ORT := $(foreach a,$(ACTIONS),$(DATA)/metrics/ort_$(a).parquet)
NNRT := $(foreach a,$(ACTIONS),$(DATA)/metrics/nnrt_$(a).parquet)
SR := $(foreach a,$(ACTIONS),$(DATA)/metrics/sr_$(a).parquet)
DAGGER_DEPTH := 3
# DAgger's depths (the report draws its rates against depth when there are several, e.g.
# `make all DAGGER_DEPTHS="2 3"`, a DAgger run more per depth; docs/benchmarks.md has their times).
DAGGER_DEPTHS ?= $(DAGGER_DEPTH)
DAGGER := $(foreach d,$(DAGGER_DEPTHS),$(DATA)/metrics/dagger_ort_$(d).parquet)
UNTIL_DOCKED := $(DATA)/episodes_until_docked.parquet
ORT_UNTIL_DOCKED := $(foreach a,$(ACTIONS),$(DATA)/metrics/ort-untildocked_$(a).parquet)
EVALUATION := $(DATA)/evaluation/closed_loop.parquet
# Where the agent and DAgger's trees fail: a search of their start box (the summary is written last).
FALSIFY_AGENT := $(DATA)/falsify/agent_summary.parquet
FALSIFY_DAGGER := $(DATA)/falsify/all-dagger-ort-$(DAGGER_DEPTH)_summary.parquet
FALSIFY_OPTIONS := --budget 2000 --baseline uniform --safety-map --jobs 1
DISTILL := $(DATA)/distill/front.parquet
REPORT := $(DATA)/report/index.html
# Code stamps: a stage's target depends on the stamp of the code that makes it (version and a hash of
# every module it uses), rewritten only when that code changed; so after an upgrade `make all` reruns
# the stages whose code changed, and those downstream of them.
CODE := $(DATA)/.stamps
COMMANDS := collect fit-lmt fit-ort fit-nnrt fit-sr dagger evaluate report falsify distill
CODE_STAMPS := $(foreach c,$(COMMANDS),$(CODE)/$(c).stamp)
# Every stage's start and end go to one log; `make all` ends by drawing this run's stages as a Gantt
# chart, with its wall time and the machine's speed (so times of different days compare).
TIMELINE := $(DATA)/.timeline.jsonl
MAKE_RUN := $(shell date +%s)
TIMED = $(BIN)/python -m dockxai.timeline run $(TIMELINE) $(1) $(MAKE_RUN) --

.PHONY: install test test-deep mutation lint bench all agent distill docs clean FORCE

install: $(STAMP)

# torch first, pinned: it is the CPU build on disk; a looser pin pulls a CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest -q --durations=15

lint: $(STAMP)
	$(BIN)/ruff check dockxai tests bench docs

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

all: $(STAMP) $(REPORT)
	@echo "report: $(REPORT) (and $(DATA)/report/report.md)"
	@$(BIN)/python -m dockxai.timeline show $(TIMELINE) $(MAKE_RUN)
	@$(BIN)/python -m dockxai.timeline calibrate

$(CODE_STAMPS) &: FORCE | $(STAMP)
	@$(BIN)/python -m dockxai.stamps $(CODE) $(COMMANDS)

FORCE:

# Each stage passes only the options that differ from its defaults (`dockxai COMMAND --help`).
$(EPISODES): $(AGENT) $(CODE)/collect.stamp | $(STAMP)
	$(call TIMED,collect) $(DOCKXAI) collect --force

$(LMT): $(EPISODES) $(CODE)/fit-lmt.stamp | $(STAMP)
	$(call TIMED,fit-lmt) $(FIT) fit-lmt

$(DATA)/metrics/ort_%.parquet: $(EPISODES) $(CODE)/fit-ort.stamp | $(STAMP)
	$(call TIMED,fit-ort-$*) $(FIT) fit-ort --action $* --jobs 1

# One ridge weight (the one that fit the docking data best) keeps `make all` within its time.
$(DATA)/metrics/nnrt_%.parquet: $(EPISODES) $(CODE)/fit-nnrt.stamp | $(STAMP)
	$(call TIMED,fit-nnrt-$*) $(FIT) fit-nnrt --action $* --lambdas 1e-6

# The default budget of evaluations per action, one engine thread each, two actions at a time
# (make's jobs), beside the tree fits; evaluate sails every formula of each front, so it waits for them.
$(DATA)/metrics/sr_%.parquet: $(EPISODES) $(CODE)/fit-sr.stamp | $(STAMP)
	$(call TIMED,fit-sr-$*) $(FIT) fit-sr --action $* --jobs 1

# DAgger's five ORTs of one depth; one process for its fits, as make runs another stage beside it.
$(DATA)/metrics/dagger_ort_%.parquet: $(EPISODES) $(AGENT) $(CODE)/dagger.stamp | $(STAMP)
	$(call TIMED,dagger-$*) $(FIT) dagger --model ort --depth $* --jobs 1

# One DAgger run at a time: a run locks the dagger-ort models of every depth.
$(filter-out $(firstword $(DAGGER)),$(DAGGER)): | $(firstword $(DAGGER))

# The thesis' heuristic as a comparison arm: the same starts, each episode cut where it first
# docks, and plain imitation on it up to DAgger's depth.
$(UNTIL_DOCKED): $(AGENT) $(CODE)/collect.stamp | $(STAMP)
	$(call TIMED,collect-until-docked) $(FIT) collect --until-docked --force

$(DATA)/metrics/ort-untildocked_%.parquet: $(UNTIL_DOCKED) $(CODE)/fit-ort.stamp | $(STAMP)
	$(call TIMED,fit-ort-untildocked-$*) $(FIT) fit-ort --episodes-table until-docked --action $* --max-depth $(DAGGER_DEPTH) --jobs 1

# DAgger, the longest single job after the ORT sweeps, starts early so that short jobs fill the end.
$(EVALUATION): $(AGENT) $(LMT) $(DAGGER) $(ORT) $(NNRT) $(SR) $(ORT_UNTIL_DOCKED) $(CODE)/evaluate.stamp | $(STAMP)
	$(call TIMED,evaluate) $(DOCKXAI) evaluate

# The agent's search needs nothing but the agent, so it runs early beside the fits; the trees' search
# waits for DAgger (and for the agent's: both write falsify/).
$(FALSIFY_AGENT): $(AGENT) $(CODE)/falsify.stamp | $(STAMP)
	$(call TIMED,falsify-agent) $(FIT) falsify agent $(FALSIFY_OPTIONS)

$(FALSIFY_DAGGER): $(AGENT) $(DATA)/metrics/dagger_ort_$(DAGGER_DEPTH).parquet $(CODE)/falsify.stamp | $(STAMP) $(FALSIFY_AGENT)
	$(call TIMED,falsify-dagger) $(FIT) falsify all=dagger-ort:$(DAGGER_DEPTH) $(FALSIFY_OPTIONS)

$(REPORT): $(EVALUATION) $(FALSIFY_AGENT) $(FALSIFY_DAGGER) $(CODE)/report.stamp | $(STAMP)
	$(call TIMED,report) $(DOCKXAI) report

# The size sweep of DAgger-trained controllers (not part of `all`: a DAgger run per candidate; its time is
# in docs/benchmarks.md), then the report again with its front and the chosen controller.
$(DISTILL): $(EPISODES) $(AGENT) $(CODE)/distill.stamp | $(STAMP)
	$(call TIMED,distill) $(DOCKXAI) distill

distill: $(DISTILL) $(REPORT)
	$(call TIMED,report) $(DOCKXAI) report

# Retrain the shipped agent from scratch (not part of `all`; under an hour on 2 cores, the README has the measured time).
agent: $(STAMP)
	$(DOCKXAI) train-agent --out $(DATA)/agent
	cp $(DATA)/agent/agent.pt $(AGENT)
	cp $(DATA)/agent/training_log.parquet $(dir $(AGENT))training_log.parquet

docs: $(STAMP)
	$(BIN)/python docs/generate_cli_reference.py
	$(BIN)/python docs/generate_schemas.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
	find $(DATA) -mindepth 1 ! -name README.md -exec rm -rf {} +

# The property tests with many more examples than `make test` draws, afresh each run (tests/profiles.py).
test-deep: $(STAMP)
	HYPOTHESIS_PROFILE=deep $(BIN)/python -m pytest -q -m hypothesis

# Mutation testing of the code the study's claims rest on (docs/mutation.md; not part of `make test` or CI):
# mutmut, two mutants at a time, over the functions bench/mutation_report.py names; prints per module and in
# total the mutants, killed, survived, timeout and the score, and the wall time. Its files stay in mutants/.
MUTATION_STAMP := $(VENV)/.mutation.stamp
$(MUTATION_STAMP): pyproject.toml | $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,mutation]'
	touch $@

mutation: $(MUTATION_STAMP)
	OMP_NUM_THREADS=1 $(BIN)/python bench/mutation_report.py run --max-children 2
