# make run   : the main job (Dyna-MG with MixFS, 25 runs x 300 episodes) on its defaults
# make test  : the tests (the slow learning tests in a reduced form; FULL=1 for all of them)
# Both create .venv on first use and install the project into it.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
TORCH  ?= torch==2.13.0

.PHONY: run test lint bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first, so that the project's range is met without fetching another build
	$(BIN)/pip install "$(TORCH)"
	$(BIN)/pip install -e ".[dev]"
	touch $@

run: $(BIN)/.installed
	$(BIN)/python -m mixfs_torch.navigate $(ARGS)

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q $(if $(FULL),--full) $(ARGS)

lint: $(BIN)/.installed
	$(BIN)/ruff check mixfs_torch tests tools

bench: $(BIN)/.installed
	$(BIN)/python tools/bench.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache
