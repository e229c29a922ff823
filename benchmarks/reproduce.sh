#!/usr/bin/env bash
# Every recorded number under benchmarks/results/, in the order they were produced
# for this release. Run from the repository root after `make venv`. Each record's folder
# also holds its command in its README.md (benchmarks/results/README.md lists them); the
# evaluations that only feed the model cards write under runs/ (their records left the tree;
# they are in the git history at commit d62c290).
# The shipped model's run takes about 1.6 h on one CPU core, the curve runs about an hour;
# the rest about an hour on 2 cores.
set -euo pipefail
PY=.venv/bin/python
LAPCTL=.venv/bin/lapctl

# 1. training (the shipped model: one run, resumed three times; the three seeds of the
#    improved preset's curve)
$LAPCTL train --preset improved --set train_every=4 --set epsilon_end=0.02 --set feature_loss_weight=0 --scenario mixed --episodes 2500 --seed 0 --out runs/dqn_ship --threads 1 --no-progress
$LAPCTL train --resume --out runs/dqn_ship --episodes 4000 --threads 1 --no-progress
$LAPCTL train --resume --out runs/dqn_ship --episodes 6000 --threads 1 --no-progress
$LAPCTL train --resume --out runs/dqn_ship --episodes 8000 --threads 1 --no-progress
#    the improved preset's three-seed curve (bf16 updates: about half the time on a CPU with AMX)
$LAPCTL train --preset improved --precision bf16 --scenario A --seeds 1,2,3 --workers 3 --out runs/improved_A3 --no-progress
#    the paper preset's three-seed curve: the first 1000 of its 8000 episodes (sixth session)
for s in 1 2 3; do
    $LAPCTL train --preset paper --scenario A --episodes 1000 --precision bf16 --seed $s --threads 1 --no-progress --out runs/paper_A/seed_$s
done
#    the single-seed runs that chose the preset (benchmarks/results/dqn_experiments/; they ran
#    through DQNConfig.from_preset("improved", **overrides), which these flags reproduce; the
#    "changed" column of summary.md lists each run's differences from the preset as it is now)
A1="--preset improved --scenario A --episodes 1000 --seed 1 --threads 1 --no-progress"
$LAPCTL train $A1 --set train_every=4 --set feature_loss_weight=0 --set epsilon_end=0.02 --out runs/exp/base_s1
$LAPCTL train $A1 --precision bf16 --set train_every=4 --set feature_loss_weight=0 --out runs/exp/bf_e0_s1
$LAPCTL train $A1 --precision bf16 --set feature_loss_weight=0 --out runs/exp/bf_e0_te2_s1
$LAPCTL train $A1 --precision bf16 --set train_every=4 --out runs/exp/bf_e0_feat_s1
$LAPCTL train $A1 --precision bf16 --set train_every=4 --set feature_loss_weight=0 --set gamma=0.8 --episodes 403 --out runs/exp/bf_e0_g80_s1
# (the recorded PER run raised beta over its episodes, an earlier schedule; this one over 20 000 steps)
$LAPCTL train $A1 --prioritized-replay --set train_every=4 --set feature_loss_weight=0 --set epsilon_end=0.02 --episodes 366 --out runs/exp/per_s1
$LAPCTL train $A1 --set train_every=1 --set feature_loss_weight=0 --set epsilon_end=0.02 --episodes 195 --out runs/exp/te1_s1
$LAPCTL train --preset improved --precision bf16 --scenario A --set train_every=4 --set feature_loss_weight=0 --seeds 1,2,3 --workers 2 --out runs/improved_A2 --no-progress
$PY benchmarks/dqn_experiments.py runs/exp/base_s1 runs/exp/bf_e0_s1 runs/improved_A2/seed_2 runs/improved_A2/seed_3 runs/exp/bf_e0_te2_s1 \
    runs/exp/bf_e0_feat_s1 runs/exp/bf_e0_g80_s1 runs/exp/per_s1 runs/exp/te1_s1 --out benchmarks/results/dqn_experiments

# 2. evaluation of the shipped model on fresh seeds, and packaging with its card
#    (the stages in runs/eval/dqn_eval_candidates/ were evaluated the same way)
$LAPCTL eval runs/dqn_ship/model.safetensors --scenarios A,B,C --episodes 1000 --workers 2 --out runs/eval/dqn_eval_recover --quiet
$LAPCTL eval runs/dqn_ship/model.safetensors --tasks track --scenarios A,B,C --track-episodes 30 --workers 2 --out runs/eval/dqn_eval_track --quiet
$PY benchmarks/ship_model.py runs/dqn_ship runs/eval/dqn_eval_recover runs/eval/dqn_eval_track \
    --train-command "lapctl train --preset improved --set train_every=4 --set epsilon_end=0.02 --set feature_loss_weight=0 --scenario mixed --episodes 2500 --seed 0 --out runs/dqn_ship --threads 1 --no-progress, then --resume to 4000, 6000 and 8000 episodes" \
    --wall-s 5809.6
#    the scenario-C model: the shipped run fine-tuned on C alone (sixth session)
cp -r runs/dqn_ship runs/dqn_ship11
$LAPCTL train --resume --out runs/dqn_ship11 --episodes 9500 --scenario C --threads 1 --no-progress
$LAPCTL eval runs/dqn_ship11/model.safetensors --scenarios A,B,C --episodes 1000 --workers 2 --out runs/eval/dqn_eval_candidates/ship11_9500_finetune_C --quiet
$LAPCTL eval runs/dqn_ship11/model.safetensors --scenarios C --episodes 1000 --seed 0 --workers 1 --out runs/eval/dqn_eval_C/recover_seed0 --quiet
$LAPCTL eval runs/dqn_ship11/model.safetensors --tasks track --scenarios C --track-episodes 30 --workers 1 --out runs/eval/dqn_eval_C/track --quiet
$PY benchmarks/ship_model.py runs/dqn_ship11 runs/eval/dqn_eval_candidates/ship11_9500_finetune_C \
    runs/eval/dqn_eval_C/recover_seed0 runs/eval/dqn_eval_C/track --name dqn_recover_C --wall-s 7061.1
#    the scenario-B model (and the A fine-tune that did not help A), the same way with a lower rate
for X in A B; do
    cp -r runs/dqn_ship runs/dqn_ft$X
    $LAPCTL train --resume --out runs/dqn_ft$X --episodes 9500 --scenario $X --learning-rate 1e-4 --epsilon-end 0 --snapshot-every 500 --threads 1 --no-progress
done
$LAPCTL eval runs/dqn_ftA/model.safetensors --scenarios A --episodes 1000 --seed 12345 --workers 1 --out runs/eval/dqn_eval_candidates/ftA_9500_A_only/recover_seed12345 --quiet
$LAPCTL eval runs/dqn_ftA/model.safetensors --scenarios A --episodes 1000 --seed 0 --workers 1 --out runs/eval/dqn_eval_candidates/ftA_9500_A_only/recover_seed0 --quiet
$LAPCTL eval runs/dqn_ftB/model.safetensors --scenarios B --episodes 1000 --seed 12345 --workers 1 --out runs/eval/dqn_eval_B/recover_seed12345 --quiet
$LAPCTL eval runs/dqn_ftB/model.safetensors --scenarios B --episodes 1000 --seed 0 --workers 1 --out runs/eval/dqn_eval_B/recover_seed0 --quiet
$LAPCTL eval runs/dqn_ftB/model.safetensors --tasks track --scenarios B --track-episodes 30 --workers 2 --out runs/eval/dqn_eval_B/track --quiet
$PY benchmarks/ship_model.py runs/dqn_ftB runs/eval/dqn_eval_B/recover_seed12345 runs/eval/dqn_eval_B/recover_seed0 \
    runs/eval/dqn_eval_B/track --name dqn_recover_B --wall-s 6915.6

#    the fine-tuned A and B models on hard starts: the commands in
#    benchmarks/results/dqn_hard_starts/README.md

# 3. the controller comparison (the paper's scenario table and Table 2 at its counts)
$LAPCTL bench --suite scenarios --episodes 5000 --controllers random,ibvs,ibvs-discrete,ibvs-oracle --workers 2 --quiet --out benchmarks/results/suite_scenarios_5000
$LAPCTL bench --suite scenarios --episodes 5000 --controllers dqn --dqn-fine-tuned --workers 2 --quiet --out benchmarks/results/suite_scenarios_dqn_5000
$LAPCTL bench --suite scenarios --episodes 5000 --controllers dqn --dqn-models paper=lapctl/assets/models/dqn_paper_A1.safetensors,improved=lapctl/assets/models/dqn_improved_A1.safetensors --workers 2 --out benchmarks/results/suite_scenarios_preset_models_5000
$LAPCTL bench --suite table2 --track-episodes 500 --controllers ibvs,ibvs-discrete,random --workers 2 --out benchmarks/results/suite_table2_500
$LAPCTL bench --suite table2 --track-episodes 500 --controllers dqn --workers 2 --quiet --out benchmarks/results/suite_table2_dqn_500
$LAPCTL bench --suite table2 --track-episodes 500 --controllers dqn --dqn-models paper=lapctl/assets/models/dqn_paper_A1.safetensors,improved=lapctl/assets/models/dqn_improved_A1.safetensors --workers 2 --out benchmarks/results/suite_table2_presets_500
$PY benchmarks/suite_training_curves.py --root runs/improved_A3 --root runs/paper_A
#    the shipped model's failures: on the 1000 episodes per scenario of the former suite_scenarios
#    record (the same seeds give the same DQN episodes without the other controllers)
$LAPCTL bench --suite scenarios --episodes 1000 --controllers dqn --workers 2 --quiet --out runs/suite_scenarios_1000
$PY benchmarks/dqn_failures.py --results runs/suite_scenarios_1000 --scenario A --all-starts --out benchmarks/results/dqn_failures_A
$PY benchmarks/dqn_failures.py --results runs/suite_scenarios_1000 --scenario C --all-starts --out benchmarks/results/dqn_failures_C

# 4. performance
$PY benchmarks/ibvs_convergence.py --episodes 10 --steps 40
$PY benchmarks/perf_qp.py
$PY benchmarks/perf_vision.py
$PY benchmarks/perf_sim.py
$PY benchmarks/perf_dqn_update.py --repeats 10 --out benchmarks/results/perf_dqn_update
$PY benchmarks/perf_dqn.py --steps 2000 --repeats 1 --threads 1 --out benchmarks/results/perf_dqn/perf_dqn
$PY benchmarks/perf_dqn.py --steps 2000 --threads 1 --seeds 0,1,2,3 --precision fp32,bf16 --out benchmarks/results/perf_dqn_seeds/perf_dqn
$PY benchmarks/perf_dqn.py --steps 2000 --threads 1 --seeds 4,5 --precision bf16 --inference-repeats 100 --out benchmarks/results/perf_dqn_seeds/perf_dqn_seeds_4_5
$PY benchmarks/perf_dqn.py --steps 2000 --threads 1 --seeds 6,7 --precision bf16 --inference-repeats 100 --out benchmarks/results/perf_dqn_seeds/perf_dqn_seeds_6_7
$PY benchmarks/perf_dqn.py --steps 2000 --threads 1 --seeds 0,1,2,3,4,5,6,7 --algorithms improved --precision fp32,bf16 --inference-repeats 200 --out benchmarks/results/perf_dqn_improved/perf_dqn
$PY benchmarks/dqn_precision.py --precisions fp32,onnxruntime --episodes 100 --timing-rounds 10 --out benchmarks/results/dqn_runtime/dqn_runtime
$PY benchmarks/scaling.py --repeats 2
