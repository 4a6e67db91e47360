# Two entry points, each doing its own set-up in a virtual environment (.venv):
#   make reproduce   -- the main job on the built-in paper example (writes out/); installs
#                       the core and the plot extra only: no torch (the shipped agent runs
#                       in numpy, platoon_env.rl.numpy_actor)
#   make test        -- the test suite in .venv (adds torch and the rl, dev and torchrl extras), then
#                       the docs site built with --strict (the docs extra), then
#                       the core tests in .venv/floors, an environment with exactly the
#                       declared floors (.ci/floors.py), then the RLlib/Ray, distributed
#                       evaluation and Tianshou tests in .venv-ray (ray pins its own
#                       gymnasium), then the JAX env under JaxMARL's wrappers in
#                       .venv-jaxmarl (jaxmarl pins its own gymnasium too)
# torch comes from `pip install torch==$(TORCH_VERSION)` with pip's configured index; set
# TORCH_INDEX_URL to take it from another, e.g. PyTorch's CPU wheels on Linux:
#   make test TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
VENV ?= .venv
FLOORS_VENV ?= $(VENV)/floors
PY := $(VENV)/bin/python
FPY := $(FLOORS_VENV)/bin/python
PYTHON ?= python3
TORCH_VERSION ?= 2.13.0
TORCH_INDEX_URL ?=
# One BLAS thread per process: scipy's small dense kernels (expm, L-BFGS-B) slow down
# 50-100x on a shared 2-core machine when OpenBLAS spins up threads.
export OPENBLAS_NUM_THREADS ?= 1
export OMP_NUM_THREADS ?= 1

# The test modules that need only the core and matplotlib (no torch, no SB3): the floors
# environment runs these.
FLOORS_TESTS := tests/test_floors.py tests/core/test_config.py tests/core/test_dynamics.py \
	tests/core/test_game.py tests/core/test_model.py tests/core/test_sim.py \
	tests/core/test_sim_scalar.py tests/core/test_initial_states.py tests/core/test_scenarios.py \
	tests/envs/test_parallel.py tests/envs/test_spaces.py tests/envs/test_batch.py \
	tests/envs/test_vector.py tests/envs/test_centralized.py \
	tests/analysis/test_nashconv.py tests/analysis/test_best_response.py \
	tests/analysis/test_evaluation.py tests/rl/test_numpy_actor.py \
	tests/zoo/test_specs.py tests/reports/test_plots.py tests/test_readme.py tests/cli/test_main.py \
	tests/baselines
# These match their messages in numpy 2's spelling (np.True_, "bool"; numpy 1.x: True,
# "bool_"); tests/test_floors.py checks the same refusals in either spelling.
FLOORS_DESELECT := \
	tests/envs/test_spaces.py::test_scalar_refuses_non_real_actions_naming_the_agent \
	tests/envs/test_parallel.py::test_non_real_and_misshapen_actions_are_refused \
	tests/envs/test_centralized.py::test_centralized_refuses_misshapen_and_non_real_actions

# core + plot extra: what the main job needs
$(VENV)/.core: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[plot]'
	touch $@

# the torch step: pinned, from TORCH_INDEX_URL when set
TORCH_INSTALL = -m pip install -q $(if $(TORCH_INDEX_URL),--index-url $(TORCH_INDEX_URL)) \
	'torch==$(TORCH_VERSION)'

# + torch + the rl and dev extras
$(VENV)/.full: $(VENV)/.core
	$(PY) $(TORCH_INSTALL)
	$(PY) -m pip install -q -e '.[rl,dev,torchrl,jax,docs,release]' 'torch==$(TORCH_VERSION)'
	touch $@

$(FLOORS_VENV)/.installed: pyproject.toml .ci/floors.py
	$(PYTHON) -m venv $(FLOORS_VENV)
	$(FPY) .ci/floors.py > $(FLOORS_VENV)/floors.txt
	$(FPY) -m pip install -q -c $(FLOORS_VENV)/floors.txt -e '.[plot]' \
		pytest pytest-xdist hypothesis
	touch $@

install: $(VENV)/.full

reproduce: $(VENV)/.core
	$(VENV)/bin/platoon-env reproduce --out out

test: test-full test-docs test-floors test-ray test-jaxmarl

# the frameworks that need ray's pinned gymnasium run in test-ray, not here
RAY_TESTS := tests/frameworks/test_rllib.py tests/frameworks/test_ray_eval.py \
	tests/frameworks/test_tianshou.py

test-full: $(VENV)/.full
	$(PY) -m pytest -n 2 tests $(addprefix --ignore=,$(RAY_TESTS))

# the edit loop: every test not marked slow (each test module keeps quick ones)
test-quick: $(VENV)/.full
	$(PY) -m pytest -n 2 -m "not slow" tests $(addprefix --ignore=,$(RAY_TESTS))

# On a Python the floors have no wheels for, say so (and fail under CI).
test-floors:
	@if $(PYTHON) .ci/floors.py --supported; then \
		$(MAKE) --no-print-directory floors-run; \
	elif [ -n "$$CI" ]; then exit 1; \
	else echo "test-floors: skipped on this Python"; fi

floors-run: $(FLOORS_VENV)/.installed
	PLATOON_FLOORS=$(FLOORS_VENV)/floors.txt $(FPY) -m pytest -n 2 $(FLOORS_TESTS) \
		$(addprefix --deselect ,$(FLOORS_DESELECT))

lint: $(VENV)/.full
	$(VENV)/bin/ruff check platoon_env baselines scripts tests
	$(VENV)/bin/mypy

.PHONY: install reproduce test test-full test-quick test-floors floors-run lint

# the docs site (mkdocs.yml, from docs/ and the docstrings) into site/
docs: $(VENV)/.full
	$(VENV)/bin/mkdocs build --strict -d site

# CI's docs check: --strict fails on a broken link, anchor or docstring reference
test-docs: $(VENV)/.full
	@d=$$(mktemp -d) && trap 'rm -rf "$$d"' EXIT && \
		NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict -d "$$d"

.PHONY: docs test-docs

# test-ray: the RLlib/Ray, distributed-evaluation and Tianshou tests, in a virtual
# environment of their own because ray[rllib] pins its own gymnasium (docs/frameworks.md).
# The ray step of CI (.ci/ray.sh runs it).
RAY_VENV ?= .venv-ray
RAY_PY := $(RAY_VENV)/bin/python

$(RAY_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(RAY_VENV)
	echo '*' > $(RAY_VENV)/.gitignore
	$(RAY_PY) -m pip install -q --upgrade pip
	$(RAY_PY) $(TORCH_INSTALL)
	$(RAY_PY) -m pip install -q -e '.[rllib,tianshou,dev]' 'torch==$(TORCH_VERSION)'
	touch $@

test-ray: $(RAY_VENV)/.installed
	@# pointless without its frameworks: fail here rather than skip every test
	$(RAY_PY) -c "import ray, ray.rllib, tianshou"
	RAY_USAGE_STATS_ENABLED=0 $(RAY_PY) -m pytest -p no:cacheprovider $(RAY_TESTS)

.PHONY: test-ray

# test-jaxmarl: the JAX env under JaxMARL's own wrappers, in a virtual environment of its
# own because jaxmarl pins its own gymnasium (docs/jax.md).
JAXMARL_VENV ?= .venv-jaxmarl
JAXMARL_PY := $(JAXMARL_VENV)/bin/python
JAXMARL_TESTS := tests/jax/test_env.py::test_under_jaxmarls_own_log_wrapper

$(JAXMARL_VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(JAXMARL_VENV)
	echo '*' > $(JAXMARL_VENV)/.gitignore
	$(JAXMARL_PY) -m pip install -q --upgrade pip
	$(JAXMARL_PY) -m pip install -q -e '.[jax,dev]' 'jaxmarl==0.2.0'
	touch $@

test-jaxmarl: $(JAXMARL_VENV)/.installed
	@# pointless without jaxmarl: fail here rather than skip its test
	$(JAXMARL_PY) -c "import jaxmarl.wrappers.baselines"
	$(JAXMARL_PY) -m pytest -p no:cacheprovider $(JAXMARL_TESTS)

.PHONY: test-jaxmarl
