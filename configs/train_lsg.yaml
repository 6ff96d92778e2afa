# lsg on Block ID train (val for early stopping), on 2 CPU cores: lite encoder (width 0.5)
# with 256/64 FPS centres, bf16 autocast + torch.compile, cached indices; see BUILD-NOTES
# "Training on CPU" for the accuracy-versus-compute study behind these settings.
# Paper settings except lr: Adam 1e-3 (paper 2e-4; the CPU budget allows ~15 epochs, not 2000), batch 16,
# plateau x0.5, patience 50/150 (prior) and 20/50 (head).
name: blocks_lsg
data: data/blocks
out_dir: runs
method: lsg
width: 0.5
npoint: [256, 64]
nsample: [32, 64]
bf16: true
compile: true
train_views: 4
val_clouds: 2000
batch_size: 16
lr: 1.0e-3
warmup_steps: 200
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 2000
time_budget_min: 4
seed: 0
