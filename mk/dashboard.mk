# Dashboard (issue 8): the browser tests drive Debian's chromium with Playwright for Python
# (installed in .venv by pyproject; never `playwright install`). Installed once, idempotently.
.PHONY: dashboard-deps dashboard-test dashboard-screenshots

TEST_DEPS += dashboard-deps

dashboard-deps:
	@command -v chromium >/dev/null || (apt-get update && apt-get install -y chromium)
	@test -x /usr/bin/chromium || { echo "dashboard tests need /usr/bin/chromium" >&2; exit 1; }

dashboard-test: $(STAMP) dashboard-deps
	@$(PY) -m pytest -q -p no:cacheprovider tests/dashboard

# Refresh the committed screenshots from the browser tests' stack (docs/dashboard/*.png).
dashboard-screenshots: $(STAMP) dashboard-deps
	@FORKSIGHT_DASHBOARD_SCREENSHOTS=docs/dashboard $(PY) -m pytest -q -p no:cacheprovider \
	  tests/dashboard/test_dashboard_browser.py
