# One-command set-up: every target that needs Python bootstraps .venv itself.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TORCH_VERSION := 2.13.0
# No wheel cache: open3d, torch and rerun would sit on disk twice (a CI machine ran out of space).
PIP_FLAGS := --no-cache-dir

.PHONY: demo test test-slow bench info clean-venv

$(STAMP): pyproject.toml Makefile
	@if [ "$$(id -u)" = "0" ] && ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
		echo "installing libusb-1.0-0 (needed by open3d)"; \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	fi
	@ldconfig -p | grep -q 'libusb-1.0.so.0' || { echo "libusb-1.0-0 missing: run 'sudo apt-get install libusb-1.0-0'"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q $(PIP_FLAGS) --upgrade pip
	$(BIN)/pip install -q $(PIP_FLAGS) torch==$(TORCH_VERSION)
	$(BIN)/pip install -q $(PIP_FLAGS) -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/chadet-viz demo --overwrite

test: $(STAMP)
	$(BIN)/python -m pytest

# The real-viewer test needs a Vulkan driver: Debian's software one (mesa) is enough.
test-slow: $(STAMP)
	@if [ "$$(id -u)" = "0" ] && ! dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1; then \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1) >/dev/null; \
	fi
	$(BIN)/python -m pytest -m slow

bench: $(STAMP)
	$(BIN)/chadet-viz bench

info: $(STAMP)
	$(BIN)/chadet-viz info

clean-venv:
	rm -rf $(VENV)
