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
  - {name: mlp, label: MLP, checkpoints: [fliptosee/weights/mlp_blocks.pt, fliptosee/weights/mlp_blocks_s1.pt,
                                         fliptosee/weights/mlp_blocks_s2.pt]}
  - {name: lsg, label: LSG, checkpoints: [fliptosee/weights/lsg_blocks.pt, fliptosee/weights/lsg_blocks_s1.pt,
                                         fliptosee/weights/lsg_blocks_s2.pt]}
  - {name: gmm, label: GMM-MDN, checkpoints: [fliptosee/weights/gmm_blocks.pt, fliptosee/weights/gmm_blocks_s1.pt,
                                         fliptosee/weights/gmm_blocks_s2.pt],
     rankings: [density, robustness, joint], heads: [mode_supervised, candidate_aligned]}
  - {name: vmf, label: vMF-MDN, checkpoints: &vmf_seeds [fliptosee/weights/vmf_blocks.pt, fliptosee/weights/vmf_blocks_s1.pt,
                                                     fliptosee/weights/vmf_blocks_s2.pt],
     rankings: [density, robustness, joint], heads: [mode_supervised, candidate_aligned]}
  # ours, beyond the paper: FlipToSee with the observed hull check (hull faces join the candidates)
  - {name: vmf_hull, label: FlipToSee + hull check, checkpoints: *vmf_seeds,
     rankings: [joint], heads: [candidate_aligned], hull: true}
  # ours, beyond the paper: each prediction averaged with the prediction on the cloud's mirror image
  - {name: vmf_mirror, label: vMF-MDN + mirror average, checkpoints: *vmf_seeds,
     rankings: [density, joint], heads: [candidate_aligned], mirror: true}
  - {name: flip}
  - {name: random}
workers: 2
cache_dir: cache/verify
results_dir: results
seed: 0
