# Fine-tune of the committed vMF prior on the sampling patterns users' clouds have (issue 39,
# 1b): each cached Block ID training view sampled one of six ways (geometry/patterns.py), drawn
# from its seed: the renderer's farthest points, random pixels, a voxel grid, and depth noise,
# holes or grazing-angle dropout before farthest points.  The val views stay farthest points.
# Starts from fliptosee/weights/vmf_blocks.pt (same network), 20 epochs on one cosine from
# 3e-4, then the robustness heads.  benchmarks/view_robustness.py before and after tells
# whether the patterns and the low camera bands come within 3 points of the best.
#   .venv/bin/fliptosee train --config configs/train_vmf_views.yaml
name: blocks_vmf_views
data: data/blocks
out_dir: runs
method: vmf
init_from: fliptosee/weights/vmf_blocks.pt
view_patterns: [fps, pixels, voxel, noise+fps, holes+fps, grazing+fps]
width: 0.5
npoint: [256, 64]
nsample: [32, 64]
bf16: auto
compile: true
train_views: 4
val_clouds: 2000
batch_size: 16
lr: 3.0e-4
warmup_steps: 100
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 20
cosine_from_epoch: 0
cosine_restarts: []
restart_lr: 0.0
time_budget_min: 0
seed: 0
