# fliptosee demo --config configs/demo.yaml: the README's main job (same as the built-in defaults).
# The L tetromino block on its most probable face, two exploratory regrasps, CHSA proposals
# until the learned prior's weights are committed (then: method: vmf).
regrasps: 2
method: chsa
k: 5
html: demo.html
out_dir: demo_out
seed: 0
station:
  object: l_block
  start_yaw_deg: 20.0
planner:
  placement_samples: 6
  max_attempts: 4
  ik_starts: 2
