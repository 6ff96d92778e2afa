# gmm on Block ID train (val for early stopping), on 2 CPU cores: lite encoder (width 0.5)
# with 256/64 FPS centres, bf16 autocast (where native) + torch.compile, cached indices; see BUILD-NOTES
# "Training on 2 CPU cores" and "Committed weights" for the accuracy-versus-compute study behind these settings.
# Paper settings except lr and the epoch cap: Adam 1e-3 (paper 2e-4), batch 16, plateau x0.5,
# patience 50 (plateau) / 150 (early stop), heads early-stopped at 50 (constant lr, no plateau); 40 epochs (paper: up to 2000), the last 20 on a
# cosine decay to 0; ~60 min on 2 cores (an epoch cap, not a time budget, so the same command
# trains the same number of steps).
name: blocks_gmm
data: data/blocks
out_dir: runs
method: gmm
width: 0.5
npoint: [256, 64]
nsample: [32, 64]
bf16: auto   # bf16 autocast where the CPU has native bf16 (AMX / AVX512-BF16), float32 elsewhere
compile: true
train_views: 4
val_clouds: 2000
batch_size: 16
lr: 1.0e-3
warmup_steps: 200
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 40
cosine_from_epoch: 20
time_budget_min: 0
seed: 0
