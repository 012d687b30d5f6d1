# damper-gateway: `make demo` and `make test` do all the set-up they need.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
# Two sets in the one venv, a stamp each: the demo's (the runtime and its figures: 386 MB;
# the compiled kernel, numba and llvmlite, would add 210 MB and save little: the demo's time
# is the plant's) and everything the checks and the tests use (every extra, the test and lint
# tools). `make demo` then `make test` adds to the demo's venv; `make test` then `make demo`
# installs nothing more.
DEMO_EXTRAS := plot
TEST_EXTRAS := design,plot,fast,live,fleet,parquet,test,dev
DEMO_STAMP  := $(VENV)/.installed-demo
STAMP       := $(VENV)/.installed-test

.PHONY: demo lint test check bench bench-vcan analyze observer clean system-deps install-service install-units

$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(DEMO_STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install --quiet -e '.[$(DEMO_EXTRAS)]'
	touch $@

$(STAMP): pyproject.toml | $(VENV)/bin/python
	$(BIN)/python -m pip install --quiet -e '.[$(TEST_EXTRAS)]'
	touch $@

# The shipped default observer (gateway/data/observer.json: `make observer` re-designs it),
# the plant emulator and the gateway together in lockstep on python-can's virtual bus over an
# ISO 8608 class C road and the paper's sinusoidal bumps, then the whole vehicle: four
# corners on one correlated road (a line each, a 2×2 figure).
demo: $(DEMO_STAMP)
	@mkdir -p $(OUT)
	$(BIN)/damper-gateway demo iso-c sine vehicle-iso-c --out $(OUT)

# Debian packages the tests use, installed as root on Debian when missing (what and why is
# said first); elsewhere, or with SKIP_SYSTEM_DEPS=1 (`SKIP_SYSTEM_DEPS=1 make test`), nothing
# is installed and the tests that need a missing one skip, naming the package and the switch.
DEB_SYSTEMD := systemd
DEB_VCAN    := qemu-system-x86 linux-image-amd64 busybox-static can-utils
SKIP_SYSTEM_DEPS ?=
system-deps:
	@missing() { for p in "$$@"; do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "ok installed" || printf ' %s' $$p; \
	done; }; \
	systemd="$$(missing $(DEB_SYSTEMD))"; vcan="$$(missing $(DEB_VCAN))"; \
	if [ -z "$$systemd$$vcan" ]; then exit 0; fi; \
	if [ -n "$(SKIP_SYSTEM_DEPS)" ]; then \
	  echo "SKIP_SYSTEM_DEPS=$(SKIP_SYSTEM_DEPS): not installing$$systemd$$vcan (the tests that need them will skip)"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  [ -z "$$systemd" ] || echo "installing$$systemd (systemd-analyze checks the units in systemd/)"; \
	  [ -z "$$vcan" ] || echo "installing$$vcan (the vcan bench runs in a qemu guest where this kernel has no CAN)"; \
	  echo "  (SKIP_SYSTEM_DEPS=1 make test installs nothing; the tests that need them then skip)"; \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$systemd $$vcan >/dev/null 2>&1 || \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$systemd $$vcan >/dev/null; }; \
	else echo "note: missing Debian packages:$$systemd$$vcan (the tests that need them will skip)"; fi

# Gateway and emulator as separate processes over SocketCAN vcan0 (a qemu guest if needed).
bench-vcan: $(STAMP) system-deps
	$(BIN)/python bench/vcan/run.py

# The project's checks, configured in pyproject.toml: ruff's rules over the code, the
# benchmarks and the tests, ruff's format over the package, mypy over the package.
lint: $(STAMP)
	$(BIN)/ruff check gateway design bench tests examples
	$(BIN)/ruff format --check gateway design
	$(BIN)/mypy gateway design

# Every test, on all cores (pytest-xdist; a test's group, `xdist_group`, stays on one worker),
# with the coverage of gateway/ and design/ (pytest-cov: one line a module not fully covered,
# then the total). SKIP_SYSTEM_DEPS=1: install no Debian packages (see system-deps).
PYTEST_WORKERS ?= auto
test: $(STAMP) lint system-deps
	SKIP_SYSTEM_DEPS=$(SKIP_SYSTEM_DEPS) $(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadgroup \
	  --cov --cov-report=term:skip-covered --durations=15

# The edit loop's tier (about a minute): ruff, then the tests but the slow ones, the vcan
# bench and the benchmark scripts (markers slow, vcan, bench in pyproject.toml), stopping at
# the first failure.
check: $(STAMP)
	$(BIN)/ruff check gateway design bench tests examples
	$(BIN)/python -m pytest -q -x -n $(PYTEST_WORKERS) --dist loadgroup -m "not slow and not vcan and not bench"

bench: $(STAMP)
	$(BIN)/python bench/accuracy/accuracy.py

analyze: $(STAMP)
	$(BIN)/damper-gateway analyze --out $(OUT)/analysis

# Re-design the shipped default observer (gateway/data/observer.json): the `design` defaults
# with the adaptation bank (another build of the solvers may change its numbers slightly).
observer: $(STAMP)
	$(BIN)/damper-gateway design --adapt --out gateway/data/observer.json

# The gateway as a service on this machine (as root): the runtime in its own venv
# (SERVICE_VENV, SERVICE_EXTRAS='[fast]' for the ahead-of-time kernel's build), then
# install-units: the command linked into PREFIX/bin, both units written with the venv's
# command as ExecStart= (no hand-made link to rely on) into SYSTEMD_DIR, the example
# configuration into CONF_DIR unless one is there, and systemd told if it runs.
PREFIX         ?= /usr/local
SERVICE_VENV   ?= /opt/damper-gateway
SERVICE_EXTRAS ?=
SYSTEMD_DIR    ?= /etc/systemd/system
CONF_DIR       ?= /etc/damper-gateway
UNITS          := damper-gateway.service damper-gateway@.service
install-service:
	$(PYTHON) -m venv $(SERVICE_VENV)
	$(SERVICE_VENV)/bin/python -m pip install --quiet '.$(SERVICE_EXTRAS)'
	$(MAKE) --no-print-directory install-units

install-units:
	test -x $(SERVICE_VENV)/bin/damper-gateway
	install -d $(PREFIX)/bin $(SYSTEMD_DIR)
	ln -sfn $(SERVICE_VENV)/bin/damper-gateway $(PREFIX)/bin/damper-gateway
	for unit in $(UNITS); do \
	  sed -e "s#/usr/local/bin/damper-gateway#$(SERVICE_VENV)/bin/damper-gateway#" \
	    -e "s#--config /etc/damper-gateway/#--config $(CONF_DIR)/#" systemd/$$unit \
	    > $(SYSTEMD_DIR)/.$$unit.tmp && chmod 644 $(SYSTEMD_DIR)/.$$unit.tmp && \
	  mv $(SYSTEMD_DIR)/.$$unit.tmp $(SYSTEMD_DIR)/$$unit || exit 1; \
	done
	test -e $(CONF_DIR)/gateway.toml || install -D -m 644 systemd/gateway.toml $(CONF_DIR)/gateway.toml
	if [ -d /run/systemd/system ] && command -v systemctl >/dev/null 2>&1; then \
	  systemctl daemon-reload; else echo "systemd is not running here: no daemon-reload"; fi

clean:
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache .coverage .coverage.*
