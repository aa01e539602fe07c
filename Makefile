# radium-pipeline: every command a user needs. `make setup` then `make test` on a fresh machine.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
TASK ?= power57
METHOD ?=
SEED ?=
EXECUTOR ?=
ARGS ?=
RESUME ?=
METHODS ?= r1,r0,gd_a,gd_r,l2c
PROFILE ?=
STUDY ?=
SEEDS ?= 0,1,2,3
MLFLOW_PORT ?= 5000
RUN ?=
BUNDLE ?=
POSES ?=
LOG ?=
TOPICS ?=
comma := ,

.PHONY: setup lock test test-fast experiment sweep study study-report bench mlflow-ui clean help
.PHONY: export robotarium-analyze car-analyze pretrain render docs-images docs-config

help:
	@echo "make setup                      one virtual environment (.venv) from the hashed locks (requirements.lock, requirements-dev.lock)"
	@echo "make lock                       regenerate both locks from pyproject.toml, keeping their versions (UPGRADE=1: newest allowed)"
	@echo "make test                       the whole test suite (Ray, vision compiles: long on 2 cores)"
	@echo "make test-fast                  the fast tier: no Ray, no vision task, nothing marked slow (under 2 min on 2 cores)"
	@echo "make experiment TASK=power57    run RADIUM (METHOD=r1|r0|gd_a|gd_r|l2c SEED=0 EXECUTOR=ray|local ARGS='rounds=5')"
	@echo "make experiment TASK=power57 RESUME=<run_id>   continue an interrupted run from its last round"
	@echo "make experiment TASK=grasp_box PROFILE=paper   the research code's settings (conf/study.yaml profiles)"
	@echo "make sweep TASK=power14 METHODS=r1,r0,gd_a,gd_r,l2c SEEDS=0,1,2,3   the method x seed grid on Ray"
	@echo "make sweep TASK=power14 RESUME=<sweep_id>   continue an interrupted sweep"
	@echo "make study PROFILE=laptop       the comparison study (conf/study.yaml: PROFILE=default|paper|laptop|smoke, or paper,laptop) + docs/results.md"
	@echo "make study RESUME=<study_id>    continue an interrupted study with its own plan (TASKS=a,b: tasks to add)"
	@echo "make study-report STUDY=<id>    rebuild a study's figures and tables from MLflow"
	@echo "make export RUN=<run_id>        the hardware bundle bundles/<task>/<run_id>/ of a finished run"
	@echo "make robotarium-analyze BUNDLE=bundles/search3v5/<run_id> POSES=poses_repaired_scenario0.npy   measured vs predicted (POSES='a.npy b.npy': several, with failure rates)"
	@echo "make car-analyze BUNDLE=bundles/highway_car/<run_id> LOG=runs.csv   hardware vs predicted failure rates (LOG='a.csv b.csv': several)"
	@echo "make car-analyze BUNDLE=bundles/highway_car/<run_id> LOG='scenario3_nominal_run1 ...' TOPICS='ego=/odom,car0=/car0/pose'   rosbag2 recordings, one run each (TOPICS: the bundle README's defaults when left out)"
	@echo "make pretrain TASK=highway      train a vision task's theta0 into envs/weights/<task>.npz (ARGS='--quick --out x.npz': a smoke run)"
	@echo "make pretrain TASK=highway CHECK=1  retrain into a temporary file and compare with the shipped one"
	@echo "make render TASK=highway        renders/<task>-seed<S>.png: what the policy sees (SEED=0)"
	@echo "make docs-images                docs/images/<task>.png of every vision task (seed 0), as the docs show them"
	@echo "make docs-config                docs/configuration.md, generated from pipeline/config.py's dataclasses"
	@echo "make bench                      the lasting benchmarks' quick modes (about 10 min on 2 cores) into bench-results/"
	@echo "make bench UPDATE=1             their full runs (much longer), written over benchmarks/results/ (the committed baselines)"
	@echo "make mlflow-ui                  the MLflow dashboard on http://127.0.0.1:$(MLFLOW_PORT)"

$(VENV)/.installed: requirements.lock requirements-dev.lock pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade "pip==26.3" "setuptools==80.9.0" "wheel==0.45.1"
	$(PY) -m pip install --quiet --require-hashes -r requirements.lock
	$(PY) -m pip install --quiet --require-hashes -r requirements-dev.lock
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

setup: $(VENV)/.installed

# both locks from pyproject.toml, with hashes: the runtime one, then the dev extra constrained by
# it (so both pin the same versions); the versions already locked stay unless UPGRADE=1
UV_COMPILE = $(VENV)/bin/uv pip compile pyproject.toml --python-version 3.11 --generate-hashes \
	--custom-compile-command "make lock" --quiet $(if $(filter 1,$(UPGRADE)),--upgrade)
lock: setup
	@case "$(UPGRADE)" in ""|0|1) ;; *) echo "error: UPGRADE must be 1 or unset, got '$(UPGRADE)'"; exit 2;; esac
	$(UV_COMPILE) -o requirements.lock
	$(UV_COMPILE) --extra dev -c requirements.lock -o requirements-dev.lock

test: setup
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder

# the markers are set in tests/conftest.py (by module, and by the tasks a test is parametrised with)
test-fast: setup
	$(PY) -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder -m "not ray and not vision and not slow"

experiment: setup
	$(PY) -m pipeline experiment $(TASK) \
		$(if $(RESUME),--resume $(RESUME)) \
		$(if $(METHOD),--method $(METHOD)) $(if $(SEED),--seed $(SEED)) \
		$(if $(EXECUTOR),--executor $(EXECUTOR)) $(if $(PROFILE),--profile $(PROFILE)) $(ARGS)

# RESUME=<id>: the run, sweep or study goes on with its own config, grid or plan (pipeline.resume)
sweep: setup
	$(PY) -m pipeline sweep $(TASK) $(if $(RESUME),--resume $(RESUME),--methods $(METHODS) --seeds $(SEEDS)) $(ARGS)

# STUDY=<id> is the older spelling of RESUME=<id>
study: setup
	$(PY) -m pipeline study $(if $(or $(RESUME),$(STUDY)),--resume $(or $(RESUME),$(STUDY)) \
		$(if $(PROFILE),--profile $(PROFILE)),--profile $(or $(PROFILE),laptop)) \
		$(if $(TASKS),--tasks $(TASKS)) $(ARGS)

study-report: setup
	$(PY) -m pipeline study-report $(STUDY) $(ARGS)

export: setup
	@test -n "$(RUN)" || { echo "usage: make export RUN=<run_id>"; exit 2; }
	$(PY) -m pipeline export $(RUN) $(ARGS)

pretrain: setup
	$(PY) -m pipeline pretrain $(TASK) $(if $(SEED),--seed $(SEED)) $(if $(CHECK),--check) $(ARGS)

render: setup
	$(PY) -m pipeline render $(TASK) $(if $(SEED),--seed $(SEED)) $(ARGS)

docs-images: setup
	for t in $$($(PY) -c "from envs.registry import VISION_TASKS; print(*VISION_TASKS)"); do \
		$(PY) -m pipeline render $$t --out docs/images/$$t.png || exit 1; done

docs-config: setup
	$(PY) -m pipeline.config_reference

robotarium-analyze: setup
	@test -n "$(BUNDLE)" -a -n "$(POSES)" || { echo "usage: make robotarium-analyze BUNDLE=<bundle folder> POSES=<poses .npy> [more .npy]"; exit 2; }
	$(PY) -m hardware_export.robotarium_analyze $(BUNDLE) $(POSES) $(ARGS)

car-analyze: setup
	@test -n "$(BUNDLE)" -a -n "$(LOG)" || { echo "usage: make car-analyze BUNDLE=<bundle folder> LOG=<pose log .csv, or rosbag2 folders, .db3 or .mcap files> [TOPICS=name=/topic,...]"; exit 2; }
	$(PY) -m hardware_export.car_analyze $(BUNDLE) $(LOG) $(foreach t,$(subst $(comma), ,$(TOPICS)),--topic $(t)) $(ARGS)

# make bench: each lasting benchmark's quick mode, results in bench-results/ (untracked);
# UPDATE=1: their full runs, written over the committed baselines in benchmarks/results/
bench: setup
	@case "$(UPDATE)" in ""|0|1) ;; *) echo "error: UPDATE must be 1 or unset, got '$(UPDATE)'"; exit 2;; esac
	@echo "make bench: $(if $(filter 1,$(UPDATE)),full runs into benchmarks/results/ (much longer: each script's docstring says),quick modes into bench-results/ (about 10 minutes on 2 cores))"
	export RADIUM_BENCH_UPDATE=$(if $(filter 1,$(UPDATE)),1,0); \
	for script in bench_powerflow bench_experiment bench_executors bench_overhead bench_render bench_vision; do \
		$(PY) benchmarks/$$script.py $(if $(filter 1,$(UPDATE)),,--quick) || exit 1; done

mlflow-ui: setup
	$(PY) -c "from pipeline.tracking import default_tracking_uri, print_runs_table_links; print_runs_table_links(default_tracking_uri(), 'http://127.0.0.1:$(MLFLOW_PORT)')"
	MLFLOW_SERVER_ENABLE_JOB_EXECUTION=false $(VENV)/bin/mlflow ui --backend-store-uri sqlite:///mlflow.db \
		--host 127.0.0.1 --port $(MLFLOW_PORT) --workers 1

clean:
	rm -rf $(VENV) .pytest_cache .jax_cache
