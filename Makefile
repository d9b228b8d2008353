# The two commands a new user needs: `make demo` and `make test`.
# Both create .venv on first use (scripts/bootstrap.sh) and reinstall only when pyproject.toml changes.
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-dev
OUT ?= out/demo

.PHONY: demo sim flat test lint bench clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	PY=$(PY) bash scripts/bootstrap.sh dev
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

test: lint
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python bench/mapping.py
	$(VENV)/bin/python bench/step.py
	$(VENV)/bin/python bench/sim.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .ruff_cache
