# fliptosee demo --config configs/demo.yaml: the README's main job (same as the built-in defaults).
# The L tetromino block on its most probable face, two exploratory regrasps, proposals from the
# learned vMF prior (weights: null = the committed fliptosee/weights/vmf_blocks.pt; or a model.pt
# from `fliptosee train`).  `--method chsa` runs the geometric baseline through the same system.
regrasps: 2
method: vmf
weights: null
k: 5
hull: false          # true: the observed hull check on the prior's proposals (ours, beyond the paper)
mirror: false        # true: the mirror average of the prior's proposals (ours, beyond the paper)
html: runs/demo/demo.html
out_dir: runs/demo
seed: 0
station:
  object: l_block
  start_yaw_deg: 20.0
planner:
  placement_samples: 6
  max_attempts: 4
  ik_starts: 2
