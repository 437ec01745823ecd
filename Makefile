# Two commands for a fresh machine: `make run` (a bundled 3D scene -> frames/) and `make test`.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test slurm-test bench validate clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,plot,surface]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/pbf run configs/paper_3d.toml --out frames/ --overwrite

# One worker per core: most tests are small scenes whose time is Taichi's one-threaded JIT.
test: $(STAMP)
	$(BIN)/python -m pytest -q -rs -n auto --dist loadgroup

# The real-Slurm tests alone: tests/slurm_cluster.py starts munged, slurmctld and one slurmd
# (needs root and `apt-get install slurm-wlm munge`; skipped, saying why, where they are missing).
slurm-test: $(STAMP)
	PATH="$$PATH:/usr/sbin:/sbin" $(BIN)/python -m pytest -q -rs tests/test_farm_slurm.py

bench: $(STAMP)
	$(BIN)/pbf bench

validate: $(STAMP)
	$(BIN)/pbf validate-physics dambreak --dim 2

clean:
	rm -rf $(VENV) frames bench_out validation .pytest_cache
