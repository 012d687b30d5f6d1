# damper-gateway: `make demo` and `make test` do all the set-up they need.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
STAMP  := $(VENV)/.installed

.PHONY: demo test bench analyze observer clean system-deps

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[design,plot,test]'
	touch $@

# Design the observer, then run the plant emulator and the gateway together in lockstep on
# python-can's virtual bus over an ISO 8608 class C road and the paper's sinusoidal bumps.
demo: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/damper-gateway design --out $(OUT)/observer.json
	$(BIN)/damper-gateway demo iso-c sine --observer $(OUT)/observer.json --out $(OUT)

# systemd-analyze checks the units; as root on Debian it is installed when missing.
system-deps:
	@command -v systemd-analyze >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq systemd >/dev/null; \
	  else echo "note: systemd-analyze missing (Debian package systemd): the unit tests will skip"; fi; }

test: $(STAMP) system-deps
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/accuracy.py

analyze: $(STAMP)
	$(BIN)/damper-gateway analyze --out $(OUT)/analysis

# Re-design the shipped default observer (gateway/data/observer.json).
observer: $(STAMP)
	$(BIN)/damper-gateway design --out gateway/data/observer.json

clean:
	rm -rf $(OUT) .pytest_cache
