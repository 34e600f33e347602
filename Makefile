# Every target runs the idempotent setup first, so each works from a fresh clone.
SHELL := /bin/bash
ENV := source scripts/env.sh &&
SEEDS ?= 0 1 2

.PHONY: setup test walk lint gaits eval-control bench-control

setup:
	@bash scripts/setup.sh

test: setup
	@$(ENV) python -m pytest -q tests

lint: setup
	@$(ENV) ruff check src tests bench

walk: setup
	@$(ENV) python -m atrias_bringup.walk

# --- robot model, gait library, controller (issue: control) -------------------------------
gaits: setup
	@$(ENV) python -m atrias_control.gaits.library build --grid $${GRID:-0.2,0.9}

eval-control: setup
	@$(ENV) python -m atrias_control.evaluate --steps 100 --seed 0

bench-control: setup
	@$(ENV) python bench/bench_controller.py
