# Arachnid developer commands. `make demo` renders a baked walk; `make test` lints and runs the tests.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
VENV42 := .venv42
PY42 := $(VENV42)/bin/python
OUT := out

.PHONY: demo test smoke42 bench zip lint clean

$(VENV)/.ready: requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements-dev.txt
	touch $@

$(VENV42)/.ready:
	$(PYTHON) -m venv $(VENV42)
	$(PY42) -m pip install --quiet --disable-pip-version-check 'bpy==4.2.*'
	touch $@

zip: $(VENV)/.ready
	$(PY) tools/build_zip.py --out $(OUT)

demo: $(VENV)/.ready
	$(PY) tools/build_zip.py --out $(OUT)
	$(PY) tools/demo.py --out $(OUT)

lint: $(VENV)/.ready
	$(PY) -m ruff check .

test: $(VENV)/.ready
	$(PY) -m ruff check .
	$(PY) tools/build_zip.py --out $(OUT)
	$(PY) -m pytest -q

smoke42: $(VENV)/.ready $(VENV42)/.ready
	$(PY) tools/build_zip.py --out $(OUT)
	$(PY42) tools/smoke.py --zip $(OUT)/arachnid.zip

bench: $(VENV)/.ready
	$(PY) tools/build_zip.py --out $(OUT)
	$(PY) bench/run.py --out $(OUT)/bench
	$(PY) bench/fuzz.py --cases 500 --seed 0 --out $(OUT)/fuzz

clean:
	rm -rf $(OUT)
