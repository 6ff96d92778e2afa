# Smoke scenario for tests: the 3-voxel L, one regrasp, no Meshcat.  It stays on the CHSA
# baseline so the smoke tests need no checkpoint; tests/test_demo.py runs it with
# `method=vmf weights=<a checkpoint trained in the test>` as well.
regrasps: 1
method: chsa
k: 5
html: null
out_dir: /tmp/fliptosee_demo_tiny
seed: 0
station:
  object: l_small
planner:
  placement_samples: 4
  max_attempts: 3
  ik_starts: 1
