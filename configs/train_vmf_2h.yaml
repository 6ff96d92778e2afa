# The vMF prior in one background run of under 2 hours on 2 CPU cores: configs/train_vmf.yaml
# (the committed weights; 190 epochs, ~3.5 h) with one schedule instead: 110 epochs on a
# single cosine from 1e-3 (after the 200-step warm-up) to 0. 98 min for the prior on 2 cores
# alone, ~8 min more for the heads; val Success@1 proxy 0.796 against the committed 0.826
# (BUILD-NOTES, "Training on 2 CPU cores"). Same model, data, batch and seed.
name: blocks_vmf_2h
data: data/blocks
out_dir: runs
method: vmf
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
max_epochs: 110
cosine_from_epoch: 0
time_budget_min: 0
seed: 0
