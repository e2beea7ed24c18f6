# Two entry points: `make demo` and `make test`. Both bootstrap .venv idempotently.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bootstrap clean bench qualify

bootstrap: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --upgrade pip
	@$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	@$(VENV)/bin/forksight demo

test: $(STAMP)
	@$(PY) -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	@$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) var build *.egg-info
