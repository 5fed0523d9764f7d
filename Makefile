# Set up a virtual environment with the tested versions, then test or run the demo.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup test demo bench lint clean

$(BIN)/hypergnc: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[all]"
	touch $@

setup: $(BIN)/hypergnc

test: setup
	HYPERGNC_REQUIRE_ALL=1 $(BIN)/python -m pytest -q

demo: setup
	$(BIN)/hypergnc hil --allow-unvalidated

bench: setup
	$(BIN)/hypergnc bench sim --robot intball2 --num-envs 4096
	$(BIN)/hypergnc bench sim --robot floating_platform --num-envs 4096

lint: setup
	$(BIN)/ruff check hypergnc tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info
