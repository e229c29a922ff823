#!/usr/bin/env bash
# Every recorded number under benchmarks/results/, in the order they were produced
# for this release. Run from the repository root after `make venv`.
# The shipped model's run takes about 1.6 h on one CPU core, the curve runs about an hour;
# the rest about an hour on 2 cores.
set -euo pipefail
PY=.venv/bin/python
LAPCTL=.venv/bin/lapctl

# 1. training (the shipped model: one run, resumed three times; the three seeds of the
#    improved preset's curve)
$LAPCTL train --preset improved --scenario mixed --episodes 2500 --seed 0 --out runs/dqn_ship --threads 1 --no-progress
$LAPCTL train --resume --out runs/dqn_ship --episodes 4000 --threads 1 --no-progress
$LAPCTL train --resume --out runs/dqn_ship --episodes 6000 --threads 1 --no-progress
$LAPCTL train --resume --out runs/dqn_ship --episodes 8000 --threads 1 --no-progress
$LAPCTL train --preset improved --scenario A --episodes 1000 --seed 1 --out runs/improved_A_s1 --threads 1 --no-progress
$LAPCTL train --preset improved --scenario A --episodes 1000 --seeds 2,3 --workers 2 --out runs/improved_A --no-progress

# 2. evaluation of the shipped model on fresh seeds, and packaging with its card
#    (the stages in benchmarks/results/dqn_eval_candidates/ were evaluated the same way)
$LAPCTL eval runs/dqn_ship/model.safetensors --scenarios A,B,C --episodes 1000 --workers 2 --out benchmarks/results/dqn_eval_recover --quiet
$LAPCTL eval runs/dqn_ship/model.safetensors --tasks track --scenarios A,B,C --track-episodes 30 --workers 2 --out benchmarks/results/dqn_eval_track --quiet
$PY benchmarks/ship_model.py runs/dqn_ship benchmarks/results/dqn_eval_recover benchmarks/results/dqn_eval_track \
    --train-command "lapctl train --preset improved --scenario mixed --episodes 2500 --seed 0 --out runs/dqn_ship --threads 1 --no-progress, then --resume to 4000, 6000 and 8000 episodes" \
    --wall-s 5809.6

# 3. the controller comparison (paper's scenario table and Table 2, reduced counts)
$PY benchmarks/suite_scenarios.py --episodes 1000 --workers 2 --quiet
$PY benchmarks/suite_table2.py --track-episodes 20 --workers 2 --quiet
$PY benchmarks/suite_training_curves.py --root runs

# 4. performance
$PY benchmarks/ibvs_convergence.py --episodes 10 --steps 40
$PY benchmarks/perf_qp.py
$PY benchmarks/perf_vision.py
$PY benchmarks/perf_sim.py
$PY benchmarks/perf_dqn_update.py --repeats 10
$PY benchmarks/perf_dqn.py --steps 600 --repeats 3 --threads 1
$PY benchmarks/scaling.py --repeats 2
