# Quick start: `make demo` (set-up + a short CPU training run), `make test` (the test suite).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test clean docs chromium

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

DEMO_RUN := checkpoints/demo-cartpole-swingup-cody

# a smoke CoDy run, then its t-SNE grid and Markov table (about 6 minutes on 2 CPU cores)
demo: $(VENV)/.installed
	$(BIN)/cody train --task cartpole-swingup --method cody --preset smoke --run-dir $(DEMO_RUN) --force
	$(BIN)/cody tsne $(DEMO_RUN)/encoder.pt --episodes 5
	$(BIN)/cody markov $(DEMO_RUN)/encoder.pt --episodes 5
	@echo ""
	@echo "Explore the latent space in the web browser:"
	@echo "  $(BIN)/cody browse $(DEMO_RUN)/encoder.pt --episodes 5 --projection pca"

# Debian's chromium, driven headless by the browser tests (tests/test_browse_browser.py)
chromium:
	@test -x /usr/bin/chromium || (apt-get update && apt-get install -y chromium)

test: $(VENV)/.installed-test chromium
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info

# regenerate the config table of docs/training.md after changing TrainConfig
docs: $(VENV)/.installed
	$(BIN)/python scripts/gen_docs.py
