# The two commands of a fresh machine: `make demo` and `make test`. Both set everything up first.
VENV ?= .venv
PY := $(VENV)/bin/python
VMORALS := $(VENV)/bin/vmorals
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo-pendulum
export MUJOCO_GL ?= egl

.PHONY: setup demo test test-all test-ddp bench results clean

$(STAMP): pyproject.toml constraints.txt scripts/setup.sh
	VENV=$(VENV) ./scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(VMORALS) --project $(DEMO_DIR) run --preset pendulum

test: $(STAMP)
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

# the DDP tests alone (also part of `make test`): train on 2 gloo processes under torchrun against 1 process
test-ddp: $(STAMP)
	$(PY) -m pytest -q tests/test_train_ddp.py

bench: $(STAMP)
	$(PY) benchmarks/bench_collect.py
	$(PY) benchmarks/bench_ray.py
	$(PY) benchmarks/bench_graph.py
	$(PY) benchmarks/bench_train.py
	$(PY) benchmarks/bench_ddp.py
	test -f $(DEMO_DIR)/models/vmorals/roa/roa.json || $(MAKE) demo
	$(PY) benchmarks/bench_predict.py --project $(DEMO_DIR)

results: $(STAMP)
	$(PY) benchmarks/results_table.py --noise --jobs 2

clean:
	rm -rf $(VENV) $(DEMO_DIR) .pytest_cache
