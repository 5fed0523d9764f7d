# Set up a virtual environment with the tested versions, then test or run the demo.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: setup mcu-tools test test-quick typecheck demo bench lint clean

# The Cortex-M tests (firmware_ref under qemu-system-arm) need Debian's ARM toolchain and emulator: installed here
# when missing and we may (root, or passwordless sudo); otherwise the test suite stops and says what to install.
MCU_PACKAGES := gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm
MCU_TOOLS := arm-none-eabi-gcc arm-none-eabi-nm arm-none-eabi-size qemu-system-arm

$(BIN)/hypergnc: pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e ".[all]"
	touch $@

setup: $(BIN)/hypergnc

mcu-tools:
	@missing=""; for p in $(MCU_TOOLS); do command -v $$p >/dev/null || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
		if [ "$$(id -u)" = 0 ]; then SUDO=""; elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; else \
			echo "missing:$$missing; install: apt-get install $(MCU_PACKAGES)"; exit 0; fi; \
		echo "installing $(MCU_PACKAGES) (missing:$$missing)"; \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq \
			--no-install-recommends $(MCU_PACKAGES) >/dev/null; \
	fi

# The type check first: a type error in the flight tier fails the test target (CI runs it, .ci/run) in seconds.
# Two pytest-xdist workers, one torch thread each (tests/conftest.py): TEST_WORKERS=1 runs the suite in one process.
TEST_WORKERS ?= 2
test: setup mcu-tools typecheck
	HYPERGNC_REQUIRE_ALL=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS)

# mypy over the flight tier (runtime/, links/, bundle.py, spec.py; [tool.mypy] in pyproject.toml)
typecheck: setup
	$(BIN)/mypy

# The tests that neither train, compile, export nor fly long real-time missions (tests/conftest.py marks the rest
# slow): the flight runtime, links, CLI, spec, architecture, deployment; the type check too.
test-quick: setup typecheck
	HYPERGNC_REQUIRE_ALL=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) -m "not slow"

demo: setup
	$(BIN)/hypergnc hil --allow-unvalidated

bench: setup
	$(BIN)/hypergnc bench sim --robot intball2 --num-envs 4096
	$(BIN)/hypergnc bench sim --robot floating_platform --num-envs 4096

lint: setup
	$(BIN)/ruff check hypergnc tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info
