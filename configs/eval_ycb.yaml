# Zero-shot YCB (the 33 kept scans; meshes from $FLIPTOSEE_YCB_DIR or --mesh-dir):
# the YCB columns of Table II and the Success@k / Recall@k figure (results/curves_ycb.png).
name: ycb
sets:
  - {name: ycb, table: data/ycb, split: ycb}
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
