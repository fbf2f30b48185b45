# Two commands on a fresh machine:
#   make run    install, then run the default scenario (scenarios/paper.yaml)
#   make test   install with the test extras, then run the test suite
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SCENARIO ?= scenarios/paper.yaml
OUT ?= runs/default

.PHONY: run test test-paper test-paper-full install install-test bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip

install: $(PY)
	$(PY) -m pip install -e .

# MAVProxy is a real external MAVLink peer in the tests. Its wheel asks for
# opencv-python (which would shadow opencv-python-headless) and GUI
# libraries it does not need for a console session, so it is installed
# without them, with the few it imports at start.
# The deployment tests check deploy/compose.yaml with Debian's docker-compose
# and build network namespaces (iproute2, root) with certificates (openssl).
SYSTEM_TOOLS := docker-compose ip openssl
install-test: install
	$(PY) -m pip install -e ".[test,ns3]"  # ns3: the optional ns-3 backend is tested too
	$(PY) -m pip install --no-deps "mavproxy>=1.8.70,<2"
	@missing=""; for t in $(SYSTEM_TOOLS); do command -v $$t >/dev/null || missing="$$missing $$t"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system tools:$$missing"; \
	  apt-get update -qq && apt-get install -y -qq docker-compose iproute2 openssl >/dev/null \
	    || { echo "could not install docker-compose, iproute2 and openssl: install them (as root) and rerun"; exit 1; }; \
	fi

run: install
	MUJOCO_GL=egl $(VENV)/bin/mtst run $(SCENARIO) --out $(OUT)

test: install-test
	MUJOCO_GL=egl $(PY) -m pytest -q

# The paper scenario with every service on (about 40 min on 2 cores), outside the default run.
test-paper: install-test
	MUJOCO_GL=egl $(PY) -m pytest -q -m paper tests/test_paper_run.py

# The whole paper scenario, end to end: until every sweep is flown (about 80 min on 2 cores, 5 UAVs per process).
test-paper-full: install-test
	MUJOCO_GL=egl $(PY) -m pytest -q -m paper_full tests/test_paper_run.py

bench: install
	$(PY) benchmarks/bench_lockstep.py

clean:
	rm -rf $(VENV) runs *.egg-info
