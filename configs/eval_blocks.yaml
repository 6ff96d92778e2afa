# Tables I and II on Block ID (test split) and Block OOD, every method, committed weights.
# Several training seeds of one method: list one checkpoint per seed (mean ± std).
# Smoke run: --set max_objects=3
name: blocks
sets:
  - {name: id, table: data/blocks, split: test}
  - {name: ood, table: data/blocks, split: ood}
methods:
  - {name: chsa}
  - {name: bbf}
  - {name: rpf}
  # MLP and LSG rows: no committed weights yet (BUILD-NOTES, known gaps); after
  # `fliptosee train --config configs/train_{mlp,lsg}.yaml`, add
  # - {name: mlp, label: MLP, checkpoints: [runs/blocks_mlp/model.pt]}
  # - {name: lsg, label: LSG, checkpoints: [runs/blocks_lsg/model.pt]}
  - {name: gmm, label: GMM-MDN, checkpoints: [fliptosee/weights/gmm_blocks.pt],
     rankings: [density, robustness, joint], heads: [mode_supervised, candidate_aligned]}
  - {name: vmf, label: vMF-MDN, checkpoints: [fliptosee/weights/vmf_blocks.pt],
     rankings: [density, robustness, joint], heads: [mode_supervised, candidate_aligned]}
  - {name: flip}
  - {name: random}
workers: 2
cache_dir: cache/verify
results_dir: results
seed: 0
