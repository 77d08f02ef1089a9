# Python >= 3.12: override with `make PYTHON=/path/to/python3.12 ...`.
# Default: pyenv's 3.12 when present (its shim needs PYENV_VERSION), else python3.12 / python3 on PATH.
PYENV_312 := $(shell command -v pyenv >/dev/null 2>&1 && pyenv versions --bare 2>/dev/null | grep -E '^3\.1[2-9]' | head -n1)
ifeq ($(origin PYTHON), undefined)
  ifneq ($(PYENV_312),)
    PYTHON := $(shell pyenv root)/versions/$(PYENV_312)/bin/python
  else
    PYTHON := $(shell command -v python3.12 || command -v python3)
  endif
endif
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_STAMP := $(VENV)/.installed-demo

.PHONY: install demo test test-fast test-isa bench docs clean

$(STAMP): pyproject.toml policies_stub/pyproject.toml env_plugin/pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null || \
	  { echo "error: need Python >= 3.12 (found '$(PYTHON)'); run 'make PYTHON=/path/to/python3.12'" >&2; exit 1; }
	@# MuJoCo (the MetaWorld tests) renders headless through EGL: mesa's EGL vendor and its software
	@# rasteriser. Installed with apt-get only when missing and only as root on Debian/Ubuntu.
	@if ! ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so.0' || ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' || \
	    ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri; \
	  else \
	    echo "warning: EGL/mesa missing; install libegl1 libegl-mesa0 libgl1-mesa-dri for MuJoCo rendering (MUJOCO_GL=egl)" >&2; \
	  fi; \
	fi
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]" -e ./policies_stub -e ./env_plugin
	$(PY) -m pip install -q --no-deps robosuite==1.5.2  # its deps are the [robosuite] extra (pyproject.toml says why)
	touch $(STAMP)

install: $(STAMP)

# The demo needs the package alone (no simulator, Ray, docs or test tools); a full install serves it too.
$(DEMO_STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null || \
	  { echo "error: need Python >= 3.12 (found '$(PYTHON)'); run 'make PYTHON=/path/to/python3.12'" >&2; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@if [ -f $(STAMP) ] && [ $(STAMP) -nt pyproject.toml ]; then echo "full install present"; else \
	  $(PY) -m pip install -q --upgrade pip && $(PY) -m pip install -q -e .; fi
	touch $(DEMO_STAMP)

demo: $(DEMO_STAMP)
	$(PY) -m examples.demo --out demo_out

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q --timeout=900

test-fast: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q -m "not slow"

# The suite under the three CPU kernel paths (native, bf16 without AMX, AVX2): bench/kernel_paths.py, which
# writes bench/results/test_isa/<CPU kind>.json and runs a path once when the CPU gives two paths the same kernels.
test-isa: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m bench.kernel_paths

bench: $(STAMP)
	$(PY) -m bench.run

# The documentation site (mkdocs.yml, pages in docs/) into site/; --strict fails on a broken link or anchor.
docs: $(STAMP)
	$(PY) -m mkdocs build --strict

clean:
	rm -rf demo_out .pytest_cache site
