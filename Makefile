PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
SB3_STAMP := $(VENV)/.installed-sb3
# extra pip arguments of the [sb3] install (default: none: PyPI only, whose torch 2.13.0
# is a CPU build here), e.g. make test-sb3 PIP_ARGS="--no-cache-dir"
PIP_ARGS ?=

.PHONY: demo test test-all test-sb3 bench lint docs docs-serve clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e .
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(TEST_STAMP)

# main job: Q-learning on the quadrotor task with and without SHERPA; ε falls from 1 to
# 0.02 over the first 120 episodes (LEARNING_VISIBLE), so the goal rate rises as the agent
# learns; about 2 minutes on 2 cores
demo: $(STAMP)
	$(BIN)/safe-explore run quadrotor-sherpa --agent qlearning --filters none,sherpa \
		--episodes 200 --seeds 2 --set exploration_rate=1.0 --set exploration_min=0.02 \
		--set exploration_episodes=120 --out results/demo

test: $(TEST_STAMP)
	$(BIN)/python -m pytest -m "not slow" -q --durations=25

$(SB3_STAMP): $(TEST_STAMP)
	$(BIN)/pip install --quiet $(PIP_ARGS) -e '.[test,sb3]'
	touch $(SB3_STAMP)

# Stable-Baselines3 under the filters (the [sb3] extra; `make test` skips these tests)
test-sb3: $(SB3_STAMP)
	$(BIN)/python -m pytest -m "not slow" -q tests/test_sb3.py

test-all: $(TEST_STAMP)
	$(BIN)/python -m pytest -q

bench: $(TEST_STAMP)
	$(BIN)/python benchmarks/bench_sherpa.py --json results/bench_sherpa.json
	$(BIN)/python benchmarks/bench_f16.py --json results/bench_f16.json
	$(BIN)/python benchmarks/bench_graphs.py --json results/bench_graphs.json
	$(BIN)/python benchmarks/bench_metrics.py --json results/bench_metrics.json
	$(BIN)/python benchmarks/bench_certified.py --json results/bench_certified.json
	$(BIN)/python benchmarks/bench_vertex_class.py --json results/bench_vertex_class.json
	$(BIN)/python benchmarks/bench_vst.py --json results/bench_vst.json
	$(BIN)/python benchmarks/bench_reliability.py --json results/bench_reliability.json
	$(BIN)/python benchmarks/bench_continuous.py --json results/bench_continuous.json
	$(BIN)/python benchmarks/bench_model_update.py --json results/bench_model_update.json
	$(BIN)/python benchmarks/bench_planar_quadrotor.py --json results/bench_planar_quadrotor.json
	$(BIN)/python benchmarks/bench_competitors.py --json results/bench_competitors.json
	$(BIN)/python benchmarks/bench_blocked.py --json results/bench_blocked.json
	$(BIN)/python benchmarks/bench_rotorpy.py --json results/bench_rotorpy.json

# ruff, then mypy (settings in pyproject.toml: strict on the seam, default elsewhere)
lint: $(TEST_STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy

# the documentation site (MkDocs Material + mkdocstrings) into site/; any warning fails it
docs: $(TEST_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# the site at http://127.0.0.1:8000 (site/index.html also opens from disk)
docs-serve: $(TEST_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs serve

clean:
	rm -rf $(VENV) results .pytest_cache
