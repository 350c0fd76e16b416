# The README's two commands: `make demo` and `make test`. Both set up a fresh machine first.
SHELL := /bin/bash
ENV := source scripts/env.sh
PY_SRC := cdpr_core cdpr_ros_common cdpr_force_node cdpr_sim_node cdpr_viz_node cdpr_tools bench test launch

.PHONY: setup demo demo-cell test lint format bench bench-kernel bench-loop bench-wakeup bench-late bench-trace bench-stress results clean

setup:
	@bash scripts/setup.sh

demo: setup
	@$(ENV) && python -m cdpr_tools.demo

demo-cell: setup  # the same rescue on /joint_states: forward kinematics, the node's own break detector
	@$(ENV) && python -m cdpr_tools.demo --cell

lint: setup
	@$(ENV) && ruff check $(PY_SRC) && ruff format --check $(PY_SRC)

format: setup
	@$(ENV) && ruff format $(PY_SRC) && ruff check --fix $(PY_SRC)

test: lint
	@$(ENV) && python -m pytest -q $(PYTEST_ARGS)

bench: bench-kernel bench-wakeup bench-loop

bench-kernel: setup
	@$(ENV) && python bench/kernel.py

bench-loop: setup
	@$(ENV) && python bench/loop.py

bench-wakeup: setup
	@$(ENV) && python bench/wakeup.py

bench-late: setup
	@$(ENV) && python bench/late_causes.py && python bench/late_causes.py --no-diagnostics

bench-trace: setup  # root: ftrace on the loop's CPU
	@$(ENV) && python bench/trace_late.py

bench-stress: setup  # ~11 min: 600 s with 2 CPU hogs and random slow extra subscribers
	@$(ENV) && python bench/stress_freshness.py $(STRESS_ARGS)

SC = $(ENV) && python -m cdpr_tools.scenario
FIG = --fig-dir docs/figures

results: setup
	@$(SC) sweep config/scenarios/r1_rescue.yaml $(FIG) --quiet
	@$(SC) run config/scenarios/r1_rescue.yaml $(FIG) --plot-until 1.5
	@$(SC) run config/scenarios/r2_rescue.yaml $(FIG) --plot-until 1.5
	@$(SC) run config/scenarios/r2_rescue_qp.yaml $(FIG) --plot-until 1.5
	@$(SC) run config/scenarios/r1_before_r0.yaml $(FIG) --plot-until 1.5
	@$(SC) run config/scenarios/ipanema1_rescue.yaml $(FIG) --plot-until 2.5
	@$(SC) workspace config/scenarios/r1_rescue.yaml config/scenarios/r2_rescue.yaml \
		config/scenarios/ipanema1_rescue.yaml $(FIG)
	@$(SC) timing config/scenarios/r1_rescue.yaml --p 8 $(FIG) --quiet
	@$(SC) timing config/scenarios/r2_rescue.yaml $(FIG) --quiet

clean:
	rm -rf build install log .pytest_cache
