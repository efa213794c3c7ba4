# backlash-study: `make help` lists the targets.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR := $(CURDIR)/.cache/numba
export MPLBACKEND := Agg

.DEFAULT_GOAL := help
.PHONY: help setup test test-fast lint bench profile ab lock clean report clean-report

help: ## list the targets
	@grep -hE '^[a-zA-Z_.-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/^([^:]+):.*## (.*)/  \1\t\2/' | expand -t 18

# The set-up installs requirements.lock with uv (same pins as pip, several times faster, a warm cache under
# ~/.cache/uv); pip is the fallback if uv cannot be had or fails. UV is a uv binary (e.g. `make setup UV=uv`);
# by default uv $(UV_VERSION) is fetched once from the package index into .cache/. uv does not read pip's
# configuration, so it gets pip's effective index settings (config files and PIP_* variables, read by pip's
# own option parser): the first line printed is pip's cert file, the others uv's arguments, one a line.
UV_VERSION := 0.13.15
UV_DIR := .cache/uv-$(UV_VERSION)
UV ?= $(UV_DIR)/bin/uv
define PIP_INDEX_TO_UV
from pip._internal.commands import create_command
o, _ = create_command("install").parse_args([])
args = ["--index-strategy", "unsafe-best-match", "--index-url", o.index_url] + ["--no-index"] * bool(o.no_index)
args += [a for u in o.extra_index_urls for a in ("--extra-index-url", u)] + [a for u in o.find_links for a in ("--find-links", u)]
args += [a for c in o.constraints for a in ("--constraints", c)]
print("\n".join([o.cert or ""] + args))
endef
export PIP_INDEX_TO_UV
PIP_INSTALL = $(VENV)/bin/pip install --quiet --disable-pip-version-check
UV_INSTALL = env $${cert:+SSL_CERT_FILE="$$cert"} $(UV) pip install --quiet --compile-bytecode --python $(PY) "$${uvargs[@]}"

# Bytecode is compiled at the set-up (uv does not by default, and pip's fallback does): where
# PYTHONDONTWRITEBYTECODE is set, as on this project's CI machine, Python never writes it, and every start
# compiled the sources of numba, scipy and the package again, 3.7 s of a 4.5-7.5 s `simulate --json` (measured).
# the set-up is timed like the report's stages (it is the first stage of `make report` on a fresh machine)
$(STAMP): requirements.lock pyproject.toml
	@start=$$(date +%s.%N); \
	$(PYTHON) -m venv $(VENV) \
	&& if { command -v $(UV) || $(PIP_INSTALL) --target $(UV_DIR) uv==$(UV_VERSION); } >/dev/null 2>&1 \
		&& uvconf=$$($(PY) -c "$$PIP_INDEX_TO_UV") && mapfile -t uvargs <<< "$$uvconf" \
		&& cert=$${uvargs[0]} && uvargs=("$${uvargs[@]:1}") \
		&& $(UV_INSTALL) -r requirements.lock && $(UV_INSTALL) --no-deps -e .; then :; \
	else echo "[setup] uv unavailable or failed; installing with pip" \
		&& $(PIP_INSTALL) -r requirements.lock && $(PIP_INSTALL) --no-deps -e .; fi \
	&& $(PY) -m compileall -q study && touch $@; rc=$$?; mkdir -p $(dir $(TIMES)); \
	awk -v s=$$start -v e=$$(date +%s.%N) -v id=$(REPORT_RUN_ID) -v rc=$$rc -v t=$$(date -u +%Y-%m-%dT%H:%M:%SZ) \
		'BEGIN { printf "%s\tsetup\t%.2f\t%d\t%s\n", id, e - s, rc, t }' >> $(TIMES); \
	echo "[setup] virtualenv $(VENV) from requirements.lock"; exit $$rc

setup: $(STAMP) ## create the virtualenv .venv from requirements.lock (idempotent)

test: $(STAMP) ## run the test suite (accuracy against the solve_ivp oracle included)
	$(PY) -m pytest -q

test-fast: $(STAMP) ## the tests without the slow oracle comparisons
	$(PY) -m pytest -q -m "not slow"

lint: $(STAMP) ## ruff on the code and tests
	$(VENV)/bin/ruff check study tests bench

bench: $(STAMP) ## speed and accuracy of the engines, as ratios measured in one run
	$(PY) bench/bench_simulate.py
	$(PY) bench/bench_ga.py
	$(PY) bench/bench_kernel.py
	$(PY) bench/bench_step.py
	$(PY) bench/bench_analyses.py
	$(PY) bench/bench_compile.py

PROFILE ?= pop40
ANNOTATE ?= 0
profile: $(STAMP) ## where the exact engine's time goes, sampled by perf (Linux; PROFILE=pop40|pop40-none|ga|one|simulate, ANNOTATE=N: the hottest instructions of N functions; about 2 min)
	$(PY) bench/profile_kernel.py --workload $(PROFILE) --annotate $(ANNOTATE)

A ?= HEAD~1
B ?= HEAD
WORKLOAD ?= pop40
ROUNDS ?= 8
ab: $(STAMP) ## two versions of the engine timed in turn (A, B: git revisions or folders; WORKLOAD=pop40|pop40-none|ga|one|simulate, ROUNDS=8; 4-6 min)
	$(PY) bench/ab_kernel.py --a $(A) --b $(B) --workload $(WORKLOAD) --rounds $(ROUNDS)

# ---------------------------------------------------------------------------------------------------------------
# The report: model file and code -> campaigns -> tables -> figures -> report.md / report.html.
# Every target below is a real file with its true prerequisites: a second `make report` does nothing, touching
# models/paper.toml reruns the stages that read it (the campaigns then reuse every stored run whose hash, which
# covers the simulated model and the engine's source but not [targets] or [published], is unchanged).
WORKERS ?= $(shell nproc)
SEEDS ?= 0-49
# seeds of the sensitivity campaigns (bounds-tight, bounds-wide, readings), against SEEDS' runs of the same seeds
SENSITIVITY_SEEDS ?= 0-19
# seeds of each baseline optimiser and variant, so the report can say how often one stalls; the GA reference
# rows of the baselines' summary are ga-haupt's runs of these seeds (so SEEDS should cover them)
BASELINE_SEEDS ?= 0-9
# (a built campaign does not rerun when only its seeds change: remove its results.parquet and the next
# `make report` computes the new seeds only, reusing the stored runs)
RESULTS := results/report
OUT := report
MODEL := models/paper.toml
ENGINE := $(wildcard study/*.py)
TIMES := $(RESULTS)/timings.tsv
export REPORT_RUN_ID := $(shell date +%s%N)
TIMED = $(PY) -m study.report.timing $(TIMES)
CAMPAIGN = $(PY) -m study campaign --model $(MODEL) --workers $(WORKERS)
ALL_VARIANTS := series,parallel,feedback,pi
# bounds sensitivity: Table 3 +-50 % (does a GA held near the paper's gains find the paper's ITAE?) and 5x wider
TIGHT_LOWER := 24.09,48.36,2.980,0.2530
TIGHT_UPPER := 72.28,145.07,8.939,0.7590
WIDE_LOWER := 0.01,0.01,0.01,0.001
WIDE_UPPER := 500,1000,100,10

CAMPAIGNS := $(addsuffix /results.parquet,$(addprefix $(RESULTS)/,ga-haupt ga-matlab bounds-tight bounds-wide readings \
	baselines))
TABLE_NAMES := closest_reading ga_distribution ga_runs convergence gain_distance bounds readings baselines \
	baselines_summary best_known margins
PAPER_TABLES := $(patsubst %,$(OUT)/tables/%.csv,paper_gains consistency engine_check)
TABLES := $(PAPER_TABLES) $(patsubst %,$(OUT)/tables/%.csv,$(TABLE_NAMES))
# the claim ledger judges the tables and the beyond stage's limit cycles (study/report/tables.py: LEDGER_INPUTS),
# so it is a stage of its own, after beyond
LEDGER := $(OUT)/tables/ledger.csv
LEDGER_INPUTS := paper_gains consistency ga_distribution bounds readings best_known margins beyond_limit_cycles
FIGURE_NAMES := fig4_pi fig4_parallel fig4_feedback fig4_series convergence itae_distribution gains_pairs bode nyquist consistency
FIGURES := $(foreach f,$(FIGURE_NAMES),$(OUT)/figures/$(f).png $(OUT)/figures/$(f).svg)
# beyond the paper (study/report/beyond.py: TABLE_NAMES, figure_names()): limit cycles, robustness, robust and
# multi-objective tuning, load step; about 2 min on 2 workers, so kept like the campaigns
BEYOND_TABLE_NAMES := config gain_sets margins limit_cycles limit_cycle_map backlash_sweep backlash_limit plant_sweeps \
	backlash_gain_map monte_carlo monte_carlo_summary load_step robust_tuning margin_cost pareto_front pareto_points
BEYOND_FIGURE_NAMES := limit_cycle_map_pi limit_cycle_map_parallel describing_function backlash_sweep \
	sweep_inertia_ratio sweep_k sweep_Td backlash_gain_map monte_carlo_pi monte_carlo_parallel monte_carlo_feedback \
	load_step pareto_overshoot pareto_delay_margin
BEYOND_TABLES := $(patsubst %,$(OUT)/tables/beyond_%.csv,$(BEYOND_TABLE_NAMES))
BEYOND_FIGURES := $(foreach f,$(BEYOND_FIGURE_NAMES),$(OUT)/figures/beyond_$(f).png $(OUT)/figures/beyond_$(f).svg)
BEYOND_CODE := study/report/beyond.py study/report/figures.py study/report/limit_cycle_figures.py \
	study/report/robustness_figures.py study/report/tuning_figures.py
# the document's code: its module and the names it imports from the others (rules, gain-set names, stage times)
DOCUMENT_CODE := study/report/document.py study/report/tables.py study/report/beyond.py study/report/paper_gains.py \
	study/report/timing.py
.PRECIOUS: $(CAMPAIGNS) $(BEYOND_TABLES) $(BEYOND_FIGURES)

report: $(OUT)/report.html $(OUT)/report.md ## the whole study: campaigns, tables, figures, report/report.{md,html}
	@$(PY) -m study.report.timing $(TIMES) --summary

# each campaign's grid; one rule runs them all
CAMPAIGN_ARGS_ga-haupt := --variants $(ALL_VARIANTS) --ga haupt --seeds $(SEEDS)
CAMPAIGN_ARGS_ga-matlab := --variants $(ALL_VARIANTS) --ga matlab --seeds $(SEEDS)
CAMPAIGN_ARGS_bounds-tight := --variants pi,parallel --ga haupt --seeds $(SENSITIVITY_SEEDS) \
	--lower $(TIGHT_LOWER) --upper $(TIGHT_UPPER)
CAMPAIGN_ARGS_bounds-wide := --variants pi,parallel --ga haupt --seeds $(SENSITIVITY_SEEDS) \
	--lower $(WIDE_LOWER) --upper $(WIDE_UPPER)
CAMPAIGN_ARGS_readings := --variants pi --ga haupt --backlash-model deadzone,physical --play total,half \
	--seeds $(SENSITIVITY_SEEDS)
CAMPAIGN_ARGS_baselines := --variants $(ALL_VARIANTS) --optimizer de,nelder-mead,cma,pymoo-ga --seeds $(BASELINE_SEEDS)

$(CAMPAIGNS): $(RESULTS)/%/results.parquet: $(MODEL) $(ENGINE) | $(STAMP)
	$(TIMED) campaign:$* -- $(CAMPAIGN) $(CAMPAIGN_ARGS_$*) --out $(@D)

$(PAPER_TABLES) &: $(MODEL) $(ENGINE) study/report/paper_gains.py | $(STAMP)
	$(TIMED) paper-gains -- $(PY) -m study.report paper-gains --model $(MODEL) --out $(OUT)/tables

# the tables read the campaigns and paper_gains.csv; the margins table is computed by the engine (study/linear.py)
$(filter-out $(PAPER_TABLES),$(TABLES)) &: $(CAMPAIGNS) $(OUT)/tables/paper_gains.csv $(MODEL) $(ENGINE) \
		study/report/tables.py | $(STAMP)
	$(TIMED) tables -- $(PY) -m study.report tables --model $(MODEL) --results $(RESULTS) --out $(OUT)/tables

# the Fig. 4 reproductions are simulated: the model and the engine are read too
$(FIGURES) &: $(TABLES) $(MODEL) $(ENGINE) study/report/figures.py study/report/paper_gains.py | $(STAMP)
	$(TIMED) figures -- $(PY) -m study.report figures --model $(MODEL) --results $(RESULTS) --tables $(OUT)/tables \
		--out $(OUT)/figures

# the optima come from the tables stage's best_known.csv (the only table it reads, so the ledger can come after
# it); the analyses are engine modules (study/*.py)
$(BEYOND_TABLES) $(BEYOND_FIGURES) &: $(OUT)/tables/best_known.csv $(MODEL) $(ENGINE) $(BEYOND_CODE) | $(STAMP)
	$(TIMED) beyond -- $(PY) -m study.report beyond --model $(MODEL) --results $(RESULTS) --tables $(OUT)/tables \
		--figures $(OUT)/figures --out $(OUT)/tables --workers $(WORKERS)

$(LEDGER): $(patsubst %,$(OUT)/tables/%.csv,$(LEDGER_INPUTS)) $(MODEL) study/report/tables.py study/report/beyond.py \
		| $(STAMP)
	$(TIMED) ledger -- $(PY) -m study.report ledger --model $(MODEL) --tables $(OUT)/tables --out $(OUT)/tables

# The document reads every table (the ledger included), the figures (embedded in the HTML), the campaigns'
# manifests and the model (provenance), and timings.tsv for the stages' wall times. timings.tsv is order-only:
# every stage appends to it, the document's own time included after the document is written, so as a normal
# prerequisite it would always be newer and a second `make report` would never be a no-op; the times it quotes
# are those of the stages that built the files. provenance.json (what the provenance section was built from) is
# the stage's third target.
$(OUT)/report.md $(OUT)/report.html $(OUT)/tables/provenance.json &: $(TABLES) $(LEDGER) $(FIGURES) $(BEYOND_TABLES) \
		$(BEYOND_FIGURES) $(CAMPAIGNS) $(MODEL) $(ENGINE) $(DOCUMENT_CODE) | $(STAMP) $(TIMES)
	$(TIMED) document -- $(PY) -m study.report document --model $(MODEL) --results $(RESULTS) --tables $(OUT)/tables \
		--figures $(OUT)/figures --out $(OUT)

# only when it is missing (a stage creates it when it first logs a time)
$(TIMES):
	mkdir -p $(@D) && touch $@

clean-report: ## remove report/ and the tables and figures (keeps the expensive campaign results)
	rm -rf $(OUT)

lock: ## re-pin requirements.lock from pyproject.toml (needs the network)
	rm -rf /tmp/backlash-lock && $(PYTHON) -m venv /tmp/backlash-lock
	/tmp/backlash-lock/bin/pip install --quiet -e '.[all,dev]' jupyter
	/tmp/backlash-lock/bin/pip freeze --exclude-editable | grep -v '^backlash-study' > requirements.lock

clean: ## remove the virtualenv and caches
	rm -rf $(VENV) .cache .pytest_cache study/__pycache__ tests/__pycache__
