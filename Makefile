# loaderhil: `make demo` and `make test` set everything up from a fresh clone.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
SOURCES := pyproject.toml setup.py LICENSE $(wildcard powertrain/csrc/*.c powertrain/csrc/*.h gateway/csrc/*.c)

.PHONY: all venv demo lint test test-fast test-vcan bench clean distclean

all: venv

# An editable install (the C extensions are built in place). setuptools warns on every editable install
# that a folder named like the package is in the working directory: here that folder *is* the package.
$(STAMP): $(SOURCES)
	@echo "loaderhil: setting up $(VENV): Python packages and the C extensions (about a minute the first time)"
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	@PYTHONWARNINGS='ignore:Editable installation' $(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	@echo "loaderhil: $(VENV) is ready"
	@touch $@

# The gateway's hot path compiled by mypyc from its own sources (gateway/native.py); a no-op when the build
# in place was made from the sources as they are (a changed module is rebuilt, ~40 s)
venv: $(STAMP)
	@$(PY) -m gateway.nativebuild --quiet

demo: venv
	$(VENV)/bin/loaderhil demo

# Lint first (a lint error fails CI), the fast suite on the host, then the vcan suite (in a QEMU guest
# when this kernel has no CAN).
test: lint test-fast test-vcan

# ruff (style, imports, bugbear) over the repository and mypy over both packages (pyproject.toml)
lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

# The HTML report test renders the report in headless Chromium (Debian's chromium package)
test-fast: venv
	@command -v chromium >/dev/null 2>&1 || { echo "loaderhil: installing Debian's chromium (HTML report rendering test)"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	  || echo "loaderhil: could not install chromium; the report rendering test will be skipped (pytest says so)"; }
	$(PY) -m pytest -q -m "not vcan"

# Every test marked `vcan` (the back-to-back suite rerun on socketcan/vcan0, the multi-process and
# can-utils interop tests) on real SocketCAN. Mandatory: if the guest cannot boot or a test fails, this fails.
# Two vCPUs in the guest: the gateway (SCHED_FIFO, pinned to the last CPU) gets one, the ECM emulator,
# candump and pytest the other (docs/vcan-vm.md "What the guest needs"; ignored on a host with CAN).
VCAN_ENV := LOADERHIL_TEST_INTERFACE=socketcan LOADERHIL_TEST_CHANNEL=vcan0
VCAN_VM_OPTS ?= --cpus 2
test-vcan: venv
	vcan_setup/vcan-run $(VCAN_VM_OPTS) -- env $(VCAN_ENV) $(abspath $(PY)) -m pytest -m vcan -p no:cacheprovider -rfEs $(PYTEST_VCAN_ARGS)

# Every benchmark runs even when one misses its goal (each says which on stderr); the target fails at the end
BENCHES := model codec loop record
bench: venv
	@failed=""; for b in $(BENCHES); do $(VENV)/bin/loaderhil bench $$b --json || failed="$$failed $$b"; done; \
	  if [ -n "$$failed" ]; then echo "loaderhil: benchmarks that missed a goal:$$failed" >&2; exit 1; fi

clean:
	rm -rf build *.egg-info .pytest_cache out
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
	find powertrain gateway -name '*.so' -delete
	rm -rf gateway/_native

distclean: clean
	rm -rf $(VENV)
