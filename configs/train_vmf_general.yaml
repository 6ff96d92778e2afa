# The general prior (issue 39 §2): the vMF prior and its robustness heads on Block ID *and* the
# shapes table (configs/shapes.yaml: boxes, plates, discs, cans, cones, cups and bowls, L/T/U
# sections, superquadrics, handles, pybullet's random objects, small polycubes), for the
# household objects users have.  YCB stays the zero-shot test set: nothing here reads it.
# Recipe: a fine-tune of the committed blocks prior (the same network; init_from), one cosine from
# 3e-4 (one cosine paid at equal CPU-hours, benchmarks/README.md "learning_curve.py"), and each
# training view sampled one of the six ways users' clouds are (view_patterns, geometry/patterns.py).
# The val proxy averages the val clouds of both tables; model selection between this and the
# blocks-only weights is on the shapes val split, verified in physics (fliptosee evaluate).
# 104-157 s an epoch at 2 threads (AVX512-BF16, idle), after ~12 min rendering the shapes views and their
# indices, so it runs in resumable legs (time_budget_min is the run's total; commit
# runs/blocks_shapes_vmf/last.pt, best.pt and log.csv):
#   .venv/bin/fliptosee train --config configs/train_vmf_general.yaml --set time_budget_min=150 threads=2 robustness_heads=false
#   ... and at last, with no budget:  .venv/bin/fliptosee train --config configs/train_vmf_general.yaml
#   .venv/bin/fliptosee publish runs/blocks_shapes_vmf/model.pt --name vmf_general
name: blocks_shapes_vmf
data: data/blocks
extra_data: [data/shapes]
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
val_clouds: 3000
batch_size: 16
lr: 3.0e-4
warmup_steps: 100
plateau_patience: 50
early_stop_patience: 150
head_patience: 50
max_epochs: 60
cosine_from_epoch: 0
cosine_restarts: []
restart_lr: 0.0
time_budget_min: 0
seed: 0
