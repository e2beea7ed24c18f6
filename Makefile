# Two entry points: `make demo` and `make test`. Both bootstrap .venv idempotently.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bootstrap clean bench qualify

# Extra prerequisites of `make test` (system packages, browsers) come from mk/*.mk files,
# each appending to TEST_DEPS; they install idempotently.
TEST_DEPS :=
.DEFAULT_GOAL := bootstrap
-include mk/*.mk

bootstrap: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --upgrade pip
	@$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	@$(VENV)/bin/forksight demo

test: $(STAMP) $(TEST_DEPS)
	@$(PY) -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	@$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) var build *.egg-info
