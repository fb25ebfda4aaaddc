# aist_selfdiag: set-up, run, test.  Needs only python3 (3.11), cmake and a C/C++ compiler;
# everything else comes from PyPI wheels into .venv (DESIGN.md section 1).
#
#   make            same as `make venv`
#   make venv       create .venv, install requirements.txt and the project, build msg_defs,
#                   colcon (requirements-colcon.txt) into .venv/colcon with .venv/bin/colcon
#   make run        the paper scenario (ARGS="--seed 3 --out runs/x" to pass options)
#   make test       the whole test suite (what .ci/run calls); PYTEST_ARGS=... to add flags
#   make lint       ruff check
#   make bench      scripts/bench.py: quick and paper, 3 runs each (ARGS="--replay" ...)
#   make clean      remove .venv, build/ and caches (runs/ is kept)

PYTHON3 ?= python3
VENV    := .venv
PY      := $(VENV)/bin/python
PIP     := $(PY) -m pip
ARGS    ?=
PYTEST_ARGS  ?=
TEST_TIMEOUT ?= 900
# two workers, a test module to each in turn (conftest puts the longest first)
TEST_WORKERS ?= 2

# The venv's python finds the ROS libraries because ros_wheels_bootstrapper (a .pth) sets
# LD_LIBRARY_PATH=<venv>/lib:... and re-executes the interpreter, once per process tree
# (guarded by _ROS_WHEELS_BOOTSTRAP_COMPLETE). A guard inherited from another venv's
# process would skip that step here, so it is not passed on.
unexport _ROS_WHEELS_BOOTSTRAP_COMPLETE

# Stamps live inside the venv: removing .venv resets them.
REQ_STAMP  := $(VENV)/.stamp-requirements
PROJ_STAMP := $(VENV)/.stamp-project
MSGS_STAMP := $(VENV)/.stamp-interfaces
COLCON_STAMP := $(VENV)/.stamp-colcon

# The folders too: their mtime changes when an interface file is added or removed.
MSG_SRCS := $(wildcard msg_defs/msg msg_defs/srv msg_defs/msg/*.msg msg_defs/srv/*.srv) \
            msg_defs/package.xml msg_defs/CMakeLists.txt

.DEFAULT_GOAL := venv
.PHONY: venv run test lint bench clean

venv: $(REQ_STAMP) $(PROJ_STAMP) $(MSGS_STAMP) $(COLCON_STAMP)

$(PY):
	$(PYTHON3) -m venv $(VENV)

# Packaging tools first (pinned in requirements.txt), then the full pinned set.
$(REQ_STAMP): requirements.txt | $(PY)
	$(PIP) install --quiet $$(grep -E '^(pip|setuptools)==' requirements.txt)
	$(PIP) install --quiet -r requirements.txt
	@touch $@

# Editable (lenient mode: aist_selfdiag/ is mapped, so new modules need no reinstall).
# setuptools' editable wheels silently drop data_files (ament index marker, package.xml,
# share/aist_selfdiag/{config,scenarios}), so those are installed into the venv prefix
# separately; they are copies, refreshed here when a YAML file changes.
KERNEL_SRCS := $(wildcard aist_selfdiag/onboard/calibration/*.c)
DATA_SRCS := $(wildcard aist_selfdiag/config/*.yaml aist_selfdiag/config/dds/* \
                         aist_selfdiag/scenarios/*.yaml)
$(PROJ_STAMP): setup.py setup.cfg package.xml resource/aist_selfdiag $(DATA_SRCS) $(KERNEL_SRCS) Makefile $(REQ_STAMP)
	PYTHONWARNINGS=ignore $(PIP) install --quiet --no-deps --no-build-isolation -e .
	PYTHONWARNINGS=ignore $(PY) setup.py --quiet install_data --install-dir "$(CURDIR)/$(VENV)"
	@touch $@

$(MSGS_STAMP): $(MSG_SRCS) scripts/build_interfaces.py $(REQ_STAMP)
	$(PY) scripts/build_interfaces.py
	@touch $@

# colcon apart from the project's packages, without its dependencies (see the file).
$(COLCON_STAMP): requirements-colcon.txt scripts/venv_colcon.sh $(REQ_STAMP)
	rm -rf $(VENV)/colcon
	$(PIP) install --quiet --no-deps --target $(VENV)/colcon -r requirements-colcon.txt
	install -m 755 scripts/venv_colcon.sh $(VENV)/bin/colcon
	@touch $@

run: venv
	$(PY) scripts/run_all.py --scenario paper $(ARGS)

test: venv
	$(PY) -m pytest -q -ra --timeout=$(TEST_TIMEOUT) -n $(TEST_WORKERS) --dist loadscope \
		--no-loadscope-reorder $(PYTEST_ARGS) test

lint: venv
	$(VENV)/bin/ruff check .

bench: venv
	$(PY) scripts/bench.py $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
	rm -f aist_selfdiag/onboard/calibration/*.so
	find . -name __pycache__ -type d -prune -not -path './.git/*' -exec rm -rf {} +
