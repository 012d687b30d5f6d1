# damper-gateway: `make demo` and `make test` do all the set-up they need.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
STAMP  := $(VENV)/.installed

.PHONY: demo lint test bench bench-vcan analyze observer clean system-deps install-service install-units

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[design,plot,test]'
	touch $@

# The shipped default observer (gateway/data/observer.json: `make observer` re-designs it),
# the plant emulator and the gateway together in lockstep on python-can's virtual bus over an
# ISO 8608 class C road and the paper's sinusoidal bumps, then the whole vehicle: four
# corners on one correlated road (a line each, a 2×2 figure).
demo: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/damper-gateway demo iso-c sine vehicle-iso-c --out $(OUT)

# Debian packages the tests use: systemd-analyze checks the units; qemu, a kernel with vcan,
# busybox and can-utils run the vcan bench where this kernel has no CAN. Installed as root
# on Debian when missing; elsewhere the tests that need them say why they skip.
DEB_PACKAGES := systemd qemu-system-x86 linux-image-amd64 busybox-static can-utils
system-deps:
	@missing=""; for p in $(DEB_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing:$$missing"; \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null 2>&1 || \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; }; \
	  else echo "note: missing Debian packages:$$missing (the tests that need them will skip)"; fi; \
	fi

# Gateway and emulator as separate processes over SocketCAN vcan0 (a qemu guest if needed).
bench-vcan: $(STAMP) system-deps
	$(BIN)/python bench/vcan/run.py

# The project's checks, configured in pyproject.toml: ruff's rules over the code, the
# benchmarks and the tests, ruff's format over the package, mypy over the package.
lint: $(STAMP)
	$(BIN)/ruff check gateway design bench tests
	$(BIN)/ruff format --check gateway design
	$(BIN)/mypy gateway design

test: $(STAMP) lint system-deps
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/accuracy.py

analyze: $(STAMP)
	$(BIN)/damper-gateway analyze --out $(OUT)/analysis

# Re-design the shipped default observer (gateway/data/observer.json): the `design` defaults
# with the adaptation bank; this command reproduces the shipped file exactly.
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
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache
