# damper-gateway: `make demo` and `make test` do all the set-up they need.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
STAMP  := $(VENV)/.installed

.PHONY: demo test bench analyze observer clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[design,plot,test]'
	touch $@

# Design the observer, simulate an ISO 8608 class C road, estimate with the project's
# observer and with the paper's published gain, and plot estimated against true force.
demo: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/damper-gateway design --out $(OUT)/observer.json
	$(BIN)/damper-gateway design --method published --out $(OUT)/observer-published.json
	$(BIN)/damper-gateway simulate iso-c -o $(OUT)/iso-c.csv
	$(BIN)/damper-gateway estimate $(OUT)/iso-c.csv -o $(OUT)/iso-c-estimate.csv \
	    --observer $(OUT)/observer.json --plot $(OUT)/iso-c-estimate.png
	$(BIN)/damper-gateway estimate $(OUT)/iso-c.csv -o $(OUT)/iso-c-estimate-paper.csv \
	    --observer $(OUT)/observer-published.json

test: $(STAMP)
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
