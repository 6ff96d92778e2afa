# mlp on Block ID train (val for early stopping), on 2 CPU cores: lite encoder (width 0.5)
# with 256/64 FPS centres, bf16 autocast + torch.compile, cached indices; see BUILD-NOTES
# "Training on CPU" for the accuracy-versus-compute study behind these settings.
# Paper settings: Adam 2e-4, batch 16, plateau x0.5, patience 50/150 (prior) and 20/50 (head).
name: blocks_mlp
data: data/blocks
out_dir: runs
method: mlp
width: 0.5
npoint: [256, 64]
nsample: [32, 64]
bf16: true
compile: true
train_views: 4
val_clouds: 2000
batch_size: 16
lr: 2.0e-4
warmup_steps: 200
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 2000
time_budget_min: 6
seed: 0
