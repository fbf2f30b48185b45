# Two commands on a fresh machine:
#   make run    install (once), then run the default scenario (scenarios/paper.yaml)
#   make test   install the test extras (once), then run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SCENARIO ?= scenarios/paper.yaml
# Results folder; empty: a new folder runs/<scenario>-<date>-<time> for each run.
OUT ?=
# Extra `mtst run` options, e.g. ARGS="--rerun spawn --deadline 30".
ARGS ?=

# Installs are stamped: they run again only when pyproject.toml (the dependencies) changes.
# The package is installed editable, so code changes need no reinstall.
STAMP := $(VENV)/.installed
STAMP_TEST := $(VENV)/.installed-test

.PHONY: run test test-long test-paper test-paper-full install install-test bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install -q -e .
	@touch $@

install: $(STAMP)

# MAVProxy is a real external MAVLink peer in the tests. Its wheel asks for
# opencv-python (which would shadow opencv-python-headless) and GUI
# libraries it does not need for a console session, so it is installed
# without them, with the few it imports at start.
# The deployment tests check deploy/compose.yaml with Debian's docker-compose
# and build network namespaces (iproute2, root) with certificates (openssl);
# the report test opens report.html in Debian's headless chromium.
SYSTEM_TOOLS := docker-compose ip openssl chromium
SYSTEM_PACKAGES := docker-compose iproute2 openssl chromium
$(STAMP_TEST): $(STAMP) pyproject.toml
	$(PY) -m pip install -q -e ".[test,ns3]"  # ns3: the optional ns-3 backend is tested too
	$(PY) -m pip install -q --no-deps "mavproxy>=1.8.70,<2"
	@missing=""; for t in $(SYSTEM_TOOLS); do command -v $$t >/dev/null || missing="$$missing $$t"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system tools:$$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSTEM_PACKAGES) >/dev/null \
	    || { echo "could not install $(SYSTEM_PACKAGES): install them (as root) and rerun"; exit 1; }; \
	fi
	@touch $@

install-test: $(STAMP_TEST)

run: $(STAMP)
	@MUJOCO_GL=egl $(VENV)/bin/mtst run $(SCENARIO) $(if $(OUT),--out $(OUT)) $(ARGS); rc=$$?; \
	if [ $$rc -eq 130 ]; then exit 130; fi; exit $$rc

# The test suite: every service in at least one whole run; about 20 minutes on 2 cores.
test: $(STAMP_TEST)
	MUJOCO_GL=egl $(PY) -m pytest -q

# The long whole runs (marked `long`) left out of `make test`; run before an issue is resolved.
test-long: $(STAMP_TEST)
	MUJOCO_GL=egl $(PY) -m pytest -q -m long

# The paper scenario with every service on (about 40 min on 2 cores), outside the default run.
test-paper: $(STAMP_TEST)
	MUJOCO_GL=egl $(PY) -m pytest -q -m paper tests/test_paper_run.py

# The whole paper scenario, end to end: until every sweep is flown.
test-paper-full: $(STAMP_TEST)
	MUJOCO_GL=egl $(PY) -m pytest -q -m paper_full tests/test_paper_run.py

bench: $(STAMP)
	$(PY) benchmarks/bench_lockstep.py

clean:
	rm -rf $(VENV) runs *.egg-info
