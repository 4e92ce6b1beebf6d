# The README's two set-up commands: `make demo` and `make test`.
# PYTHON chooses the interpreter that creates .venv, e.g.
#   make test PYTHON="env PYENV_VERSION=3.12.1 python3.12"
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench bench-peers mutate venv clean

$(PY):
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(PY) pyproject.toml
	@echo "[make] installing drake-calib with its dependencies into $(VENV)" \
	      "(Drake is large: a minute or more the first time; pip reports each package)"
	$(PY) -m pip install --upgrade --quiet pip
	$(PY) -m pip install --progress-bar on -e ".[test]"
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/drake-calib demo

test: $(STAMP)
	$(PY) -m pytest

bench: $(STAMP)
	$(PY) benchmarks/run.py

# Optional: drake-calib side by side with FIGAROH, pybotics, Pinocchio and ur-analytic-ik.
# pybotics pins numpy < 2 (it runs on numpy 2): installed without its dependencies.
bench-peers: $(STAMP)
	$(PY) -m pip install --progress-bar on -e ".[peers]"
	$(PY) -m pip install --progress-bar on --no-deps pybotics
	$(PY) benchmarks/bench_peers.py

# Mutation testing (mutmut 3.8.1, configured in pyproject.toml [tool.mutmut]): the core modules
# against the whole suite, niced, then the score per module (tools/mutation_scores.py). Hours on
# 2 cores; MUTANTS narrows it, e.g. make mutate MUTANTS='drake_calib.estimation.steps*'.
# tools/mutate_module.sh runs one module against chosen test files (the quick loop).
MUTATE_CHILDREN ?= 2
MUTANTS ?=
mutate: $(STAMP)
	$(PY) -m pip install --quiet mutmut==3.8.1
	nice -n 19 $(PY) -m mutmut run --max-children $(MUTATE_CHILDREN) $(MUTANTS)
	$(PY) tools/mutation_scores.py

clean:
	rm -rf $(VENV) out
