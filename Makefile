# Quick start: `make demo` renders the phantom into results/, `make test` runs the suite.
# Both create .venv/ on first use and check that Dr.Jit finds a usable libLLVM.
PY      := .venv/bin/python
STAMP   := .venv/.installed

.PHONY: demo test fuzz figures setup clean

setup: $(STAMP)
	@bash scripts/check_llvm.sh $(PY)

$(STAMP): pyproject.toml
	python3 -m venv .venv
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

demo: setup
	$(PY) scripts/demo.py

# (the viewer's browser tests use Debian's Chromium: installed here when run as root)
test: setup
	@bash scripts/check_chromium.sh
	$(PY) -m pytest -q tests

# every figure under results/fig_*/ (needs ../shared/data for the CT head's; installs the
# figures extra, matplotlib)
figures: setup .venv/.figures
	$(PY) scripts/make_figures.py

.venv/.figures: $(STAMP)
	$(PY) -m pip install -q -e '.[figures]'
	@touch $@

# the property-based fuzz suite with many examples per input kind (make test runs a few)
fuzz: setup
	PREINT_FUZZ_EXAMPLES=$${PREINT_FUZZ_EXAMPLES:-300} $(PY) -m pytest -q tests/test_fuzz.py tests/test_bricks_fuzz.py

clean:
	rm -rf .venv build *.egg-info plugins/*.egg-info
