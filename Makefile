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

# ... plus the test extras (and Stable-Baselines3, which tests/test_gym_sb3.py trains)
$(VENV)/.installed-test: pyproject.toml $(VENV)/.installed
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[test,sb3]'
	touch $@

DEMO_RUN := checkpoints/demo-cartpole-swingup-cody
DEMO_TRANSFER := checkpoints/demo-transfer-cartpole-balance-to-swingup
CODY := checkpoints/cartpole-balance-cody
PIXEL_SAC := checkpoints/cartpole-balance-pixel-sac
RAD := checkpoints/cartpole-balance-rad

# every tool once, on 2 CPU cores in 5 to 15 minutes: a smoke training run, a transfer of the
# shipped CoDy encoder, and t-SNE grids and a Markov table of the two shipped checkpoints
demo: $(VENV)/.installed
	@echo "== 1/5  cody train: a smoke CoDy run on cartpole-swingup"
	$(BIN)/cody train --task cartpole-swingup --method cody --preset smoke --steps 2000 --run-dir $(DEMO_RUN) --force
	@echo "== 2/5  cody transfer: the shipped cartpole-balance CoDy encoder, frozen, learns cartpole-swingup"
	$(BIN)/cody transfer --src cartpole-balance --dst cartpole-swingup --preset smoke --steps 2000 --run-dir $(DEMO_TRANSFER) --force
	@echo "== 3/5  cody tsne: the shipped CoDy and pixel-sac checkpoints (random actions: a balancing agent's frames all look alike)"
	$(BIN)/cody tsne $(CODY) --episodes 6 --grid 20x30 --policy random
	$(BIN)/cody tsne $(PIXEL_SAC) --episodes 6 --grid 20x30 --policy random
	@echo "== 4/5  cody markov: CoDy against pixel-sac on the same observations (50 episodes of random actions, each held out once, MLP regressors; about 4 minutes)"
	$(BIN)/cody markov $(CODY) $(PIXEL_SAC)
	@echo "== 5/5  cody video: one episode of each shipped agent"
	$(BIN)/cody video $(CODY)
	$(BIN)/cody video $(PIXEL_SAC)
	$(BIN)/cody video $(RAD)
	@echo ""
	@echo "Done. What the demo made:"
	@echo "  trained encoder      $(DEMO_RUN)/encoder.pt"
	@echo "  transfer curves      $(DEMO_TRANSFER)/transfer.png"
	@echo "  t-SNE grids          $(CODY)/analysis/tsne_grid.png"
	@echo "                       $(PIXEL_SAC)/analysis/tsne_grid.png"
	@echo "  Markov table + plot  $(CODY)/analysis/markov.json, markov.png"
	@echo "  videos               $(CODY)/videos/agent.mp4 (and the same in the pixel-sac and rad folders)"
	@echo ""
	@echo "Explore both latent spaces in the web browser:"
	@echo "  $(BIN)/cody browse $(CODY) $(PIXEL_SAC) --episodes 6"

# Debian's chromium, driven headless by the browser tests (tests/test_browse_browser.py)
chromium:
	@test -x /usr/bin/chromium || (apt-get update && apt-get install -y chromium)

# the suite in TEST_WORKERS processes (pytest-xdist), each test file in one of them: its
# fixtures are built once, and the two cores of the CI machine are both busy; the 30 slowest
# tests are listed at the end (where the next minutes are to be won). One BLAS/OpenMP thread
# per worker: two workers of two threads each on two cores only fight over them
TEST_WORKERS ?= 2
TEST_THREADS ?= 1
test: $(VENV)/.installed-test chromium
	OMP_NUM_THREADS=$(TEST_THREADS) $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=30

clean:
	rm -rf $(VENV) build *.egg-info

# regenerate the config table of docs/training.md after changing TrainConfig
docs: $(VENV)/.installed
	$(BIN)/python scripts/gen_docs.py
