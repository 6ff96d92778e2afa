# vmf on Block ID train (val for early stopping), lite encoder, CPU budget ~100 min.
# Paper settings: Adam 2e-4, batch 16, plateau x0.5, patience 50/150 (prior) and 20/50 (head).
name: blocks_vmf
data: data/blocks
out_dir: runs
method: vmf
width: 0.5
train_views: 8
batch_size: 16
lr: 2.0e-4
warmup_steps: 200
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 2000
time_budget_min: 100
seed: 0
