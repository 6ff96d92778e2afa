# The vMF prior trained towards convergence on Block ID (issue 40): the committed recipe's
# encoder and data (configs/train_vmf.yaml), with the schedule the learning-curve probes chose
# (benchmarks/README.md, learning_curve.py): one cosine from epoch 0 over 400 epochs, xyz input,
# M = 14, kappa <= 150, no mirror (normals, M = 20 / kappa <= 50 and mirror from epoch 0 did not
# pay at equal process CPU-hours).  ~11 h at 1 thread on an idle AVX512-BF16 box, so it runs in
# resumable legs: each leg resumes from runs/blocks_vmf_long/last.pt, committed with best.pt and
# log.csv (.gitignore lets them in).  time_budget_min is the run's wall-clock total, so each leg
# raises it; legs train the prior only, and the last one trains the robustness heads:
#   .venv/bin/fliptosee train --config configs/train_vmf_long.yaml --set time_budget_min=70 threads=1 robustness_heads=false
#   .venv/bin/fliptosee train --config configs/train_vmf_long.yaml --set time_budget_min=140 threads=1 robustness_heads=false
#   ... and at last, with no budget:  .venv/bin/fliptosee train --config configs/train_vmf_long.yaml
name: blocks_vmf_long
data: data/blocks
out_dir: runs
method: vmf
width: 0.5
npoint: [256, 64]
nsample: [32, 64]
bf16: auto
compile: true
train_views: 4
val_clouds: 2000
batch_size: 16
lr: 1.0e-3
warmup_steps: 200
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 400
cosine_from_epoch: 0
cosine_restarts: []
restart_lr: 5.0e-4
time_budget_min: 0
seed: 0
