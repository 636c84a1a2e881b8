# ckmtool: `make demo` runs the whole pipeline on the small profile, `make test` runs the tests.
# Both create .venv and install the project when needed, and are idempotent.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export PATH := $(CURDIR)/$(BIN):$(PATH)
export CKMTOOL_NO_PROGRESS ?= 0
OUT ?= artifacts/small
# pytest-xdist workers of `make test` (each runs one test file at a time: module fixtures stay shared)
TEST_JOBS ?= 2
SMALL := --profile small --out $(OUT)
# stages at a time of `make demo|fast|city|reproduce` (one per core)
JOBS ?= 2
.PHONY: install demo fast city test lint format reproduce bench clean readme-figures sionna

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -e '.[dev,ray]'
	$(BIN)/python tools/check_torch.py
	@touch $(STAMP)

# The whole chain, one recipe for every profile (tools/chain.py: the stages of dvc.yaml, JOBS at a time
# over their graph; each stage's log and time in $(3)/logs/chain/): $(1) options of the data and CKM
# stages, $(2) options of train-policy and evaluate, $(3) the artifacts folder, $(4) the data/CKM profile,
# $(5) the policy profile, $(6) --truth-ckm to evaluate with the CKM as truth too (eval-truth-ckm/).
# RESUME=1 skips the stages that a failed or interrupted run of the same command finished.
define pipeline
	$(BIN)/python tools/chain.py --title $@ --jobs $(JOBS) --out $(3) --data "$(1)" --policy "$(2)" \
	  --data-profile '$(4)' --policy-profile '$(5)' $(6) $(if $(RESUME),--resume)
	@echo "artifacts: $(3)/  (figures: $(3)/figures/, summary: $(3)/eval/summary.md, CKM sweep: $(3)/ckm_eval/cep_sweep.parquet)"
endef

# The small profile (same stage code as `dvc repro`, smaller numbers): minutes.
demo: $(STAMP)
	$(call pipeline,$(SMALL),$(SMALL),$(OUT),small,small)

# Paper-size data and CKMs, policies on the `fast` profile (docs/results.md, "Policy results"), evaluated with
# both truths (eval/: world model; eval-truth-ckm/: the paper's CKM truth).
FAST_OUT ?= artifacts
fast: $(STAMP)
	$(call pipeline,--out $(FAST_OUT),--profile fast --out $(FAST_OUT),$(FAST_OUT),,fast,--truth-ckm)

# The chain on a real city (tools/city.py: munich, florence, etoile), imported from Sionna RT's scenes
# (make sionna): data and CKMs on the `city` profile (street-level users), the maps judged by Sionna RT
# too (`sionna`), policies on `fast+city` (3 training seeds; one: CITY_POLICY_PROFILE=fast+city+one-seed),
# evaluated with both truths, into $(CITY_OUT).
CITY ?= munich
CITY_OUT ?= artifacts/city-$(CITY)
CITY_PROFILE ?= city+sionna
CITY_POLICY_PROFILE ?= fast+city
CITY_SET = $(shell $(BIN)/python tools/city.py flags $(CITY) $(CITY_OUT))
city: sionna
	$(BIN)/python tools/city.py import $(CITY) $(CITY_OUT)
	$(call pipeline,--profile $(CITY_PROFILE) --out $(CITY_OUT) $(CITY_SET),--profile $(CITY_POLICY_PROFILE) --out $(CITY_OUT) $(CITY_SET),$(CITY_OUT),$(CITY_PROFILE),$(CITY_POLICY_PROFILE),--truth-ckm)

test: $(STAMP)
	$(BIN)/python tools/check_torch.py
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -n $(TEST_JOBS) --dist loadfile

# Sionna RT for validate-world (docs/validation.md): Debian's libLLVM 19 for Dr.Jit's CPU (LLVM)
# backend (LLVM 15/16 abort in Sionna RT 2.2.0) and the `sionna` extra (sionna-rt, mitsuba, drjit).
# Needs root for apt-get; ckmtool finds the library itself (DRJIT_LIBLLVM_PATH overrides it).
sionna: $(STAMP)
	@if ! dpkg -s libllvm19 >/dev/null 2>&1; then apt-get update && apt-get install -y libllvm19; fi
	$(BIN)/python -m pip install -q -e '.[sionna]'
	$(BIN)/python -c 'from ckmtool.channel.sionna_backend import find_libllvm; print("libLLVM:", find_libllvm())'

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The paper profile through DVC (every stage, every figure), JOBS stages at a time over DVC's graph,
# with one overall progress bar and ETA (tools/reproduce.py; each stage's log in artifacts/logs/reproduce/).
reproduce: $(STAMP)
	$(BIN)/python tools/reproduce.py --jobs $(JOBS)

# Copy the figures shown in docs/results.md from the artifacts that made them ($(FAST_OUT)/figures; see docs/results.md for the commands).
README_FIGURES := $(addprefix $(FAST_OUT)/figures/,ckm_rmse_vs_cep.png fig7_ckm_predictions.png \
  fig9_convergence_oracle-cep0.png fig9_convergence_pec-cep5.png fig6_ckm_trajectories_shortest.png \
  fig6_ckm_trajectories_median.png fig77_pec_ckm_los.png fig8_damaged_pec_os.png fig10_power_payload.png \
  flight_time_vs_cep.png)
readme-figures:
	@mkdir -p docs/figures
	cp $(README_FIGURES) docs/figures/

bench: $(STAMP)
	@for f in benchmarks/*.py; do echo "# $$f"; $(BIN)/python $$f; done

clean:
	rm -rf artifacts/small artifacts/.checkpoints .pytest_cache .ruff_cache
