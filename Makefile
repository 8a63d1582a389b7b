# Quick start: `make demo` (set-up + a short CPU training run), `make test` (the test suite).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test clean docs

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# the project with its runtime dependencies (torch pinned <2.14: pip takes the CPU wheel on disk)
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check -e .
	touch $@

# ... plus the test extras
$(VENV)/.installed-test: pyproject.toml $(VENV)/.installed
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/cody train --task cartpole-swingup --method cody --preset smoke \
		--run-dir checkpoints/demo-cartpole-swingup-cody --force

test: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info

# regenerate the config table of docs/training.md after changing TrainConfig
docs: $(VENV)/.installed
	$(BIN)/python scripts/gen_docs.py
