# The two commands a new user needs: `make demo` and `make test`.
# Both create .venv on first use (scripts/bootstrap.sh) and reinstall only when pyproject.toml changes.
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-dev
# The ROS 2 wheels, rosbags and pyrealsense2 (+ apt libusb-1.0-0) are tested for real: install them.
EXTRAS ?= dev,ros,realsense
OUT ?= out/demo

.PHONY: demo sim flat test lint bench bench-perception mutation clean testdata test-export sets

$(STAMP): pyproject.toml scripts/bootstrap.sh
	PY=$(PY) bash scripts/bootstrap.sh $(EXTRAS)
	@touch $(STAMP)

# The main job: the runtime driving the built-in simulator on bundled GOAT-format episodes.
demo: $(STAMP)
	$(VENV)/bin/python -m sim_harness run --limit 3 --out $(OUT)

# The whole bundled set (30 episodes), N=1; AGENTS=2 or 3 for a team, POLICY=nearest_frontier for the baseline.
AGENTS ?= 1
POLICY ?= anygoal
PERCEPTION ?= sam3_like
sim: $(STAMP)
	$(VENV)/bin/python -m sim_harness run --agents $(AGENTS) --policy $(POLICY) --perception-model $(PERCEPTION) \
		--out out/sim_$(PERCEPTION)_$(POLICY)_n$(AGENTS)

# The runtime on a hand-built two-room flat (no episode files): a quick look at the maps.
flat: $(STAMP)
	$(VENV)/bin/edge demo --out out/flat

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# Real photos (Debian's darknet package) and a trained YOLOv8 file (nudenet 3.4.2) for the perception
# tests, fetched from the package registries into .cache/testdata (tests only, never shipped).
testdata: $(STAMP)
	bash scripts/test_data.sh

test: lint testdata
	$(VENV)/bin/python -m pytest -q

# The full-size random-init export (torch + ultralytics in their own venv, several GB; minutes).
EXPORT_VENV := .venv-export
$(EXPORT_VENV)/.installed: pyproject.toml
	$(PY) -m venv $(EXPORT_VENV)
	$(EXPORT_VENV)/bin/pip install -q -e ".[export,dev]"
	@touch $@

test-export: $(EXPORT_VENV)/.installed testdata
	$(EXPORT_VENV)/bin/python -m pytest -q -m export

bench: $(STAMP)
	$(VENV)/bin/python bench/mapping.py
	$(VENV)/bin/python bench/step.py
	$(VENV)/bin/python bench/sim.py

# The held-out episode sets into out/sets/ (bench/make_sets.sh): the earlier grid and corridor sets, checked
# unchanged, and office_ho and offroom_ho; prints each set's subtask count.
sets: $(STAMP)
	PY=$(VENV)/bin/python bash bench/make_sets.sh

# Perception latency on the models of a manifest (e.g. `python -m models.export --random-init --out out/models-random`).
MANIFEST ?= out/models-random/manifest.yaml
bench-perception: $(STAMP)
	$(VENV)/bin/python bench/perception.py --manifest $(MANIFEST)

# Mutation score of the core with mutmut (minutes of CPU, so not part of `make test` or CI): one JSON
# line {"killed": K, "survived": S, "score": K/(K+S)}; survivors' diffs in out/mutation/survivors.txt.
# MODULES="edge/mapping/occupancy.py sim_harness/metrics.py" picks the modules, MUTATION_ARGS="--resume"
# keeps the results of an interrupted run.
MODULES ?=
MUTATION_ARGS ?=
$(VENV)/.installed-mutation: pyproject.toml scripts/bootstrap.sh
	PY=$(PY) bash scripts/bootstrap.sh dev,mutation
	@touch $@

mutation: $(VENV)/.installed-mutation
	@$(VENV)/bin/python scripts/mutation.py $(MUTATION_ARGS) $(MODULES)

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .ruff_cache
