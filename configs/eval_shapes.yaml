# Model selection for the product default (issue 39 §2): the shapes table's val split (objects no
# training run saw), verified in Drake as every evaluation is.  YCB stays the test set and chooses
# nothing: whichever weights and ranking (joint, hull check, mirror) score highest here become the
# default of PlacementPrior.load(), `fliptosee predict` and `fliptosee demo`.  The general prior
# joins with --checkpoint once trained:
#   .venv/bin/fliptosee evaluate --config configs/eval_shapes.yaml \
#       --checkpoint runs/blocks_shapes_vmf/model.pt --name vmf_general --ranking density joint
# (needs data/shapes: `fliptosee dataset generate --config configs/shapes.yaml`).
name: shapes
sets:
  - {name: shapes_val, table: data/shapes, split: val}
methods:
  - {name: chsa}
  - {name: vmf, label: vMF-MDN (blocks), checkpoints: &vmf_seeds [fliptosee/weights/vmf_blocks.pt,
                                                                 fliptosee/weights/vmf_blocks_s1.pt,
                                                                 fliptosee/weights/vmf_blocks_s2.pt],
     rankings: [density, joint], heads: [candidate_aligned]}
  - {name: vmf_hull, label: FlipToSee + hull check (blocks), checkpoints: *vmf_seeds,
     rankings: [joint], heads: [candidate_aligned], hull: true}
  - {name: vmf_mirror, label: vMF-MDN + mirror average (blocks), checkpoints: *vmf_seeds,
     rankings: [joint], heads: [candidate_aligned], mirror: true}
  - {name: flip}
  - {name: random}
workers: 2
cache_dir: cache/verify
results_dir: results
seed: 0
