# make run   : the main job (Dyna-MG with MixFS, 25 runs x 300 episodes) on its defaults
# make check : the quick tier of the tests (pytest -m quick), for the inner loop
# make test  : every test (the slow learning tests in a reduced form; FULL=1 for all of them)
#              Both run in parallel, one pytest-xdist worker per core (WORKERS=1: one).
# Both create .venv on first use and install the project into it.
# make docs  : the figures of docs/ anew: the presets' sweeps into outputs/multirun/, then their
#              plots into docs/ (about ten minutes on two cores)
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
TORCH  ?= torch==2.13.0
WORKERS ?= auto
# loadgroup: the tests of an xdist_group share a worker, and so one run of its fixtures
PARALLEL := -n $(WORKERS) --dist loadgroup

.PHONY: run check test lint bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch first, so that the project's range is met without fetching another build
	$(BIN)/pip install "$(TORCH)"
	$(BIN)/pip install -e ".[dev]"
	touch $@

run: $(BIN)/.installed
	$(BIN)/python -m mixfs_torch.navigate $(ARGS)

check: $(BIN)/.installed
	$(BIN)/python -m pytest -q -m quick $(PARALLEL) $(ARGS)

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q $(PARALLEL) $(if $(FULL),--full) $(ARGS)

lint: $(BIN)/.installed
	$(BIN)/ruff check mixfs_torch tests tools

bench: $(BIN)/.installed
	$(BIN)/python tools/bench.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache .ruff_cache

# The figures of docs/*.md, drawn by the commands those pages show, into docs/ instead of
# outputs/. docs/hparams.png is a screenshot of TensorBoard's HParams tab, not drawn here.
MULTIRUN := outputs/multirun
WALLS    := [[-0.5, 1, -0.5, -0.5], [0.3, -1, 0.3, 0.4]]

.PHONY: docs
docs: $(BIN)/.installed
	$(BIN)/python -m mixfs_torch.accuracy -m experiment=fig2 hydra.sweep.dir=$(MULTIRUN)/fig2
	$(BIN)/python -m mixfs_torch.analysis fig2 $(MULTIRUN)/fig2 --out docs/fig2.png
	$(BIN)/python -m mixfs_torch.navigate -m experiment=fig4 hydra.sweep.dir=$(MULTIRUN)/fig4
	$(BIN)/python -m mixfs_torch.navigate -m experiment=fig5 hydra.sweep.dir=$(MULTIRUN)/fig5
	$(BIN)/python -m mixfs_torch.analysis navigation $(MULTIRUN)/fig4 --out docs/fig4.png \
	    --maze docs/maze_fig4.png
	$(BIN)/python -m mixfs_torch.analysis navigation $(MULTIRUN)/fig5 --out docs/fig5.png \
	    --maze docs/maze_fig5.png
	$(BIN)/python -m mixfs_torch.accuracy -m experiment=ablation_update_rule \
	    hydra.sweep.dir=$(MULTIRUN)/abl_acc
	$(BIN)/python -m mixfs_torch.navigate -m experiment=ablation_update_rule \
	    reward_sources=false,true hydra.sweep.dir=$(MULTIRUN)/abl_nav
	$(BIN)/python -m mixfs_torch.analysis ablation $(MULTIRUN)/abl_acc $(MULTIRUN)/abl_nav \
	    --out docs/ablation.png
	$(BIN)/python -m mixfs_torch.control -m experiment=mountain_car \
	    hydra.sweep.dir=$(MULTIRUN)/mountain_car
	$(BIN)/python -m mixfs_torch.analysis navigation $(MULTIRUN)/mountain_car --smooth 10 \
	    --out docs/mountain_car.png --values docs/mountain_car_values.png
	$(BIN)/python -m mixfs_torch.control -m experiment=beyond_paper \
	    hydra.sweep.dir=$(MULTIRUN)/beyond_paper
	$(BIN)/python -m mixfs_torch.control -m experiment=beyond_paper_mountain_car \
	    hydra.sweep.dir=$(MULTIRUN)/beyond_paper_mc
	$(BIN)/python -m mixfs_torch.accuracy -m experiment=beyond_paper_accuracy \
	    hydra.sweep.dir=$(MULTIRUN)/beyond_paper_acc
	$(BIN)/python -m mixfs_torch.analysis navigation $(MULTIRUN)/beyond_paper --smooth 10 \
	    --out docs/beyond_paper_maze.png
	$(BIN)/python -m mixfs_torch.analysis navigation $(MULTIRUN)/beyond_paper_mc --smooth 10 \
	    --out docs/beyond_paper_mountain_car.png
	$(BIN)/python -m mixfs_torch.analysis fig2 $(MULTIRUN)/beyond_paper_acc \
	    --out docs/beyond_paper_fig2.png
	$(BIN)/python -m mixfs_torch.navigate -m alpha=0.05,0.1 seed=0,1 runs=5 episodes=50 \
	    hydra.sweep.dir=$(MULTIRUN)/alpha
	$(BIN)/python -m mixfs_torch.analysis sweep $(MULTIRUN)/alpha --smooth 5 \
	    --plot docs/sweep_alpha.png
	$(BIN)/python -c 'import gymnasium, matplotlib.pyplot as plt, mixfs_torch; \
	    env = gymnasium.make("mixfs_torch/Maze2D-v0", walls=$(WALLS), render_mode="rgb_array"); \
	    env.reset(); plt.imsave("docs/maze_preview.png", env.render())'
