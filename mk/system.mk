# System targets (issue 7): include from the Makefile with `include mk/system.mk`.
.PHONY: compose-check system-test system-bench

# docker compose v2 plugin when present, else Debian's docker-compose (installed once).
compose-check:
	@if docker compose version >/dev/null 2>&1; then docker compose -f docker-compose.yml config -q; \
	else command -v docker-compose >/dev/null 2>&1 || \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq docker-compose); \
	  docker-compose -f docker-compose.yml config -q; fi
	@echo "docker-compose.yml: valid"

system-test: $(STAMP) compose-check
	@$(PY) -m pytest -q -p no:cacheprovider tests/system

system-bench: $(STAMP)
	@$(PY) benchmarks/system_ingest.py
	@$(PY) benchmarks/system_pick.py
	@$(PY) benchmarks/system_fleet.py

# `make test` needs the compose checker for tests/system/test_system_integration.py.
TEST_DEPS += compose-check
