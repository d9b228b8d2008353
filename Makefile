# The two commands a new user needs: `make demo` and `make test`.
# Both create .venv on first use (scripts/bootstrap.sh) and reinstall only when pyproject.toml changes.
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-dev
OUT ?= out/demo

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml scripts/bootstrap.sh
	PY=$(PY) bash scripts/bootstrap.sh dev
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/edge demo --out $(OUT)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python bench/mapping.py

clean:
	rm -rf $(VENV) out .pytest_cache .hypothesis .ruff_cache
