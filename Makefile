# Entry points used by the README and by .ci/run.
#   make demo       the main job: HIL run of the paper's scenario on embedded defaults -> out/demo/
#   make venv       create .venv (if absent) and install the project with its test extras
#   make test       the host suite and the SocketCAN (vcan) suite (scripts/make-test.sh: the guest's packages
#                   and its suite in the background, at nice 19 beside the tests that measure timing, then at
#                   nice 0 beside the host's other phases)
#   make check      the unit tests (CHECK_PATHS: no HIL run, no daemon service, no CLI round trip), the
#                   developer's fast loop (after make venv; PYTEST_ARGS too)
#   make test-host  the host suite: the tests that keep no wall-clock deadline on two workers (pytest-xdist),
#                   then the `realtime_shared` ones (daemon / HIL on the wall clock, no timing figure:
#                   tests/conftest.py) on two workers, then the other `realtime` ones (they measure timing)
#                   alone; vcan tests are deselected (pyproject's addopts)
#   make test-vcan  pytest -m vcan: here if this host has vcan0, else inside a virtme-ng guest
#                   booted from Debian's stock kernel (scripts/vcan/run-in-guest.sh)
#   make vcan-setup Debian packages + virtme-ng for test-vcan (scripts/vcan/setup-host.sh)
# PYTEST_ARGS=... is passed to pytest by check, test-host and test-vcan.

VENV        ?= .venv
PYTHON      ?= $(VENV)/bin/python
# the interpreter the venv is made from: the distribution's python3 where it has one (scripts/base-python)
BASE_PYTHON ?= $(shell scripts/base-python)
PYTEST_ARGS ?=
# the unit tests: one module at a time, in process
CHECK_PATHS ?= tests/unit

.PHONY: demo venv check test test-host test-host-workers test-host-realtime test-host-shared test-vcan vcan-setup

venv:
	test -x $(PYTHON) || $(BASE_PYTHON) -m venv $(VENV)
	$(PYTHON) -m pip install -q -e '.[test]'

DEMO_DIR ?= out/demo

demo: venv
	mkdir -p $(DEMO_DIR)
	$(VENV)/bin/amr-hil run --compare --report $(DEMO_DIR)

# the fast loop caches bytecode (__pycache__, ignored by git) even where the environment sets PYTHONDONTWRITEBYTECODE,
# as make test does (scripts/make-test.sh): compiling every project and test module again costs each worker ~5 s of CPU
check:
	PYTHONDONTWRITEBYTECODE= $(PYTHON) -m pytest -q -p no:cacheprovider -n $(HOST_WORKERS) --dist loadgroup \
	    $(CHECK_PATHS) $(PYTEST_ARGS)

test: venv
	AMRD_VENV="$(abspath $(VENV))" MAKE="$(MAKE)" scripts/make-test.sh

HOST_WORKERS ?= 2

test-host:
	rc=0; \
	$(MAKE) --no-print-directory test-host-workers || rc=$$?; \
	$(MAKE) --no-print-directory test-host-shared || rc=$$?; \
	$(MAKE) --no-print-directory test-host-realtime || rc=$$?; \
	exit $$rc

# the host suite's three phases (make test runs test-host-realtime first, then the other two; the SocketCAN guest beside them)
test-host-workers:
	$(PYTHON) -m pytest -q --durations=15 -n $(HOST_WORKERS) --dist loadgroup -m "not vcan and not realtime" $(PYTEST_ARGS)

test-host-realtime:
	$(PYTHON) -m pytest -q --durations=15 -m "realtime and not realtime_shared and not vcan" $(PYTEST_ARGS)

test-host-shared:
	$(PYTHON) -m pytest -q --durations=15 -n $(HOST_WORKERS) --dist loadgroup \
	    -m "realtime and realtime_shared and not vcan" $(PYTEST_ARGS)

test-vcan:
	AMRD_VENV="$(abspath $(VENV))" scripts/vcan/test-vcan.sh -q -rs $(PYTEST_ARGS)

vcan-setup:
	AMRD_VENV="$(abspath $(VENV))" scripts/vcan/setup-host.sh
